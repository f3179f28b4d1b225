"""The side-scan sonar's lateral range curve P(y) and the level sets Lemma 1 integrates over.

P(y) is the confidence that a target at lateral (cross-track) range |y| is detected, on the 0.5..1 scale
(0.5: nothing known). It is piecewise linear between its knots; beyond the last knot it is 0.5. The level
set {y : P(|y|) >= w} of every confidence level w is a union of closed intervals, found exactly from the
knots, so Lemma 1 becomes a sum of Gaussian CDF differences over those intervals.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from fleet.config import Config
from fleet.errors import InputError

__all__ = ["SensorCurve"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SensorCurve:
    """A piecewise-linear lateral range curve.

    Attributes:
        y_m: (n,) increasing lateral ranges of the knots, starting at 0.
        confidence: (n,) P at the knots, each in [0.5, 1].
        name: where the curve came from, for reports.
    """

    y_m: FloatArray
    confidence: FloatArray
    name: str = "curve"

    def __post_init__(self) -> None:
        y = np.asarray(self.y_m, dtype=np.float64)
        c = np.asarray(self.confidence, dtype=np.float64)
        if y.ndim != 1 or y.shape != c.shape or y.size < 2:
            raise InputError(f"sensor curve {self.name}: needs at least two (y, confidence) knots")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(c))):
            raise InputError(f"sensor curve {self.name}: knots must be finite")
        if y[0] != 0.0 or np.any(np.diff(y) <= 0):
            raise InputError(f"sensor curve {self.name}: y_m must start at 0 and increase strictly")
        if np.any(c < 0.5) or np.any(c > 1.0):
            raise InputError(f"sensor curve {self.name}: confidences must lie in [0.5, 1]")
        object.__setattr__(self, "y_m", y)
        object.__setattr__(self, "confidence", c)

    # ------------------------------------------------------------------------------------ construction

    @classmethod
    def from_csv(cls, path: str | Path) -> SensorCurve:
        """Read a ``y_m,confidence`` CSV (a header line is allowed)."""
        p = Path(path)
        ys: list[float] = []
        cs: list[float] = []
        try:
            with p.open(newline="") as fh:
                for lineno, row in enumerate(csv.reader(fh), start=1):
                    if not row or not "".join(row).strip():
                        continue
                    try:
                        y, c = float(row[0]), float(row[1])
                    except (ValueError, IndexError) as exc:
                        if lineno == 1:
                            continue  # header
                        raise InputError(f"sensor curve {p}: line {lineno} is not 'y_m,confidence': {row!r}") from exc
                    ys.append(y)
                    cs.append(c)
        except OSError as exc:
            raise InputError(f"sensor curve {p}: cannot be read ({exc.strerror})") from exc
        return cls(np.array(ys), np.array(cs), name=p.name)

    @classmethod
    def parametric(
        cls,
        *,
        nadir_confidence: float = 0.79,
        plateau_confidence: float = 0.995,
        plateau_start_m: float = 2.0,
        plateau_end_m: float = 21.0,
        fade_end_m: float = 30.0,
        name: str = "parametric",
    ) -> SensorCurve:
        """A trapezoid-like curve: rises from the nadir to a plateau, then fades to 0.5.

        The defaults approximate the field curve; shorten the plateau (for example ``plateau_end_m=12``,
        a muddy seabed) or lower it (``plateau_confidence=0.96``, cobble) for other seabeds.
        """
        y = [0.0, plateau_start_m, plateau_end_m, fade_end_m, fade_end_m + 1.0]
        c = [nadir_confidence, plateau_confidence, plateau_confidence, 0.5, 0.5]
        return cls(np.array(y), np.array(c), name=name)

    @classmethod
    def preset(cls, name: str) -> SensorCurve:
        """Named parametric seabeds: ``sand`` (like the field), ``mud`` (short plateau), ``cobble`` (low)."""
        presets = {
            "sand": {},
            "mud": {"plateau_end_m": 12.0, "fade_end_m": 18.0},
            "cobble": {"plateau_confidence": 0.96, "nadir_confidence": 0.7},
        }
        if name not in presets:
            raise InputError(f"unknown sensor curve preset {name!r}; expected one of {', '.join(presets)}")
        return cls.parametric(name=name, **presets[name])

    # ------------------------------------------------------------------------------------ evaluation

    @property
    def max_range_m(self) -> float:
        """Beyond this lateral range the curve is 0.5 (nothing learnt)."""
        above = np.nonzero(self.confidence > 0.5)[0]
        if above.size == 0:
            return 0.0
        last = int(above[-1])
        return float(self.y_m[min(last + 1, self.y_m.size - 1)])

    @property
    def max_confidence(self) -> float:
        return float(self.confidence.max())

    def __call__(self, y_m: npt.ArrayLike) -> FloatArray:
        """P(|y|), vectorised; 0.5 beyond the last knot."""
        a = np.abs(np.asarray(y_m, dtype=np.float64))
        return np.interp(a, self.y_m, self.confidence, right=0.5)

    def level_set(self, w: float) -> list[tuple[float, float]]:
        """The intervals of y >= 0 where P(y) >= w, as (start, end) pairs, merged and sorted.

        Exact for the piecewise-linear curve. An interval starting at 0 is part of a symmetric interval
        around the nadir once mirrored.
        """
        y, c = self.y_m, self.confidence
        out: list[tuple[float, float]] = []
        start: float | None = 0.0 if c[0] >= w else None
        for i in range(y.size - 1):
            c0, c1 = c[i], c[i + 1]
            y0, y1 = y[i], y[i + 1]
            if c0 < w <= c1:  # rising through w: an interval starts
                start = y0 + (w - c0) / (c1 - c0) * (y1 - y0)
            elif c0 >= w > c1:  # falling through w: an interval ends
                end = y0 + (c0 - w) / (c0 - c1) * (y1 - y0)
                if start is not None and end > start:
                    out.append((float(start), float(end)))
                elif start is not None and end == start:
                    out.append((float(start), float(end)))
                start = None
        if start is not None:  # still above w at the last knot; 0.5 beyond it
            if w <= 0.5:
                out.append((float(start), math.inf))
            else:
                out.append((float(start), float(y[-1])))
        return out

    def symmetric_intervals(self, w: float) -> list[tuple[float, float]]:
        """The level set of P(|y|) >= w on the whole line, as disjoint (a, b) intervals."""
        half = self.level_set(w)
        out: list[tuple[float, float]] = []
        for a, b in reversed(half):
            if a > 0.0:
                out.append((-b, -a))
        for a, b in half:
            if a == 0.0:
                out.append((-b, b))
            else:
                out.append((a, b))
        return sorted(out)

    @classmethod
    def from_config(cls, cfg: Config) -> SensorCurve:
        """The mission's curve: ``[sensor]`` as a CSV file (:func:`find_curve`) or parametric."""
        s = cfg.sensor
        if s.model == "csv":
            return cls.from_csv(find_curve(s.csv_path, Path(cfg.base_dir)))
        return cls.parametric(
            nadir_confidence=s.nadir_confidence,
            plateau_confidence=s.plateau_confidence,
            plateau_start_m=s.plateau_start_m,
            plateau_end_m=s.plateau_end_m,
            fade_end_m=s.fade_end_m,
        )

    def knots(self) -> Sequence[tuple[float, float]]:
        return list(zip(self.y_m.tolist(), self.confidence.tolist(), strict=True))


BUILTIN_CURVES: Final = Path(__file__).with_name("curves")
"""Lateral range curves shipped with the package (``field_lateral_range.csv``: the paper's trial)."""


def find_curve(name: str | Path, base_dir: Path = Path(".")) -> Path:
    """The CSV file of a curve: ``name`` as a path (relative to ``base_dir``, the config file's folder), else
    a curve of :data:`BUILTIN_CURVES` by that file name (so an installed ``fleet`` finds the trial's curve).

    Raises:
        InputError: Neither exists.
    """
    p = Path(name)
    here = p if p.is_absolute() else base_dir / p
    if here.exists():
        return here
    builtin = BUILTIN_CURVES / p.name
    if builtin.exists():
        return builtin
    known = ", ".join(sorted(f.name for f in BUILTIN_CURVES.glob("*.csv")))
    raise InputError(f"sensor curve {str(name)!r} not found at {here} nor among the built-in curves ({known})")
