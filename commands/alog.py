"""Reading MOOS alog files: ``time variable source value`` lines, ``%`` comments.

Unparseable lines are skipped and counted, never fatal.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleet.errors import InputError

__all__ = ["AlogSeries", "read_alog_series"]


@dataclass
class AlogSeries:
    """Time series of numeric variables read from an alog.

    Attributes:
        values: per variable, an (n, 2) array of (time_s, value).
        skipped: lines that could not be parsed (not comments, not the requested variables).
    """

    values: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    skipped: int = 0

    def paired(self, x_key: str, y_key: str) -> npt.NDArray[np.float64]:
        """(n, 3) of (t, x, y): each x sample with the y sample logged at the same time.

        MOOS posts X and Y as separate lines; they are paired by equal timestamps (within 1 ms), which is how
        pNav-style processes publish them.
        """
        for k in (x_key, y_key):
            if k not in self.values or self.values[k].size == 0:
                raise InputError(f"alog has no numeric {k} samples")
        xs, ys = self.values[x_key], self.values[y_key]
        j = np.searchsorted(ys[:, 0], xs[:, 0])
        j = np.clip(j, 0, ys.shape[0] - 1)
        jm = np.clip(j - 1, 0, ys.shape[0] - 1)
        better = np.abs(ys[jm, 0] - xs[:, 0]) < np.abs(ys[j, 0] - xs[:, 0])
        j = np.where(better, jm, j)
        ok = np.abs(ys[j, 0] - xs[:, 0]) <= 1e-3
        return np.column_stack([xs[ok, 0], xs[ok, 1], ys[j[ok], 1]])


def read_alog_series(path: str | Path, keys: Iterable[str]) -> AlogSeries:
    """Read the numeric samples of ``keys`` from an alog."""
    wanted = set(keys)
    rows: dict[str, list[tuple[float, float]]] = {k: [] for k in wanted}
    out = AlogSeries()
    p = Path(path)
    try:
        fh = p.open("r", errors="replace")
    except OSError as exc:
        raise InputError(f"alog {p}: cannot be read ({exc.strerror})") from exc
    with fh:
        for line in fh:
            if not line.strip() or line.startswith("%"):
                continue
            parts = line.split(None, 3)
            if len(parts) < 4:
                out.skipped += 1
                continue
            if parts[1] not in wanted:
                continue
            try:
                t, v = float(parts[0]), float(parts[3])
            except ValueError:
                out.skipped += 1
                continue
            if not (np.isfinite(t) and np.isfinite(v)):
                out.skipped += 1
                continue
            rows[parts[1]].append((t, v))
    for k, r in rows.items():
        arr = np.array(r, dtype=np.float64).reshape(-1, 2)
        if arr.size:
            arr = arr[np.argsort(arr[:, 0], kind="stable")]
        out.values[k] = arr
    return out
