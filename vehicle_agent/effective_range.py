"""Paper mode's spacing rule: the trial's effective sensor range, and tracks placed from the covered edge.

The field trial's code (``liampaull/PAC``, ``set_effective_range`` in ``XYCoverageMap.cpp``) convolves the
lateral range curve with the pose pdf and takes the *farthest* lateral offset whose expected confidence
exceeds a threshold (0.95: the coverage map's own completion value, which that code ran with):

    r_eff(σ) = max { r >= 0 : E[P̃(r + U)] > c },  U ~ N(0, σ²),

one-sided: P̃(y) is the curve for y >= 0 and 0.5 for y < 0 (in that code an offset that crosses the nadir
reads its confidence through an unsigned index and gets the "nothing known" value), and 0.5 beyond the
curve. The nadir is not part of the range: the farthest passing offset is taken, not a contiguous band.
Because crossing offsets count as 0.5, no offset passes once σ is large (σ > 7.1 m on the trial's curve
at 0.95); the trial's code then kept publishing its last value, which for a growing sigma is the value just
below that limit. :class:`EffectiveRange` does the same: r_eff saturates at r_eff(σ*) for σ >= σ*, σ* the
largest sigma with a passing offset. The expectation is exact (a dense quadrature of the normalised
Gaussian) on the planner's offset grid (cell_m / 4) rather than on the trial's 1 m cells.

:class:`EffectiveRangeRule` places a leg the way the trial's planner tracks it: per row (a u-bin one cell
wide), at r_eff of the pass's cross-track sigma there beyond the *covered edge*, the last cell toward the
covered side whose mean confidence reaches the completion value (the workspace's near edge when there is
none). That is the equilibrium of the trial's feedback controller, which walks from the track toward the
covered side until it meets such a cell and moves the track until that distance is r_eff.

No I/O; both classes cache per sigma and are otherwise stateless.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import numpy.typing as npt

from vehicle_agent.planning_kernels import running_median
from vehicle_agent.sensor_curve import SensorCurve

__all__ = ["LOOK_AHEAD_M", "EffectiveRange", "EffectiveRangeRule", "paper_lawnmower_offsets"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

LOOK_AHEAD_M: Final = 20.0  # the trial's planner looked this far ahead along the leg for the covered edge
_QUAD_POINTS: Final = 481  # quadrature points over +-6 sigma
_SIGMA_STEP_M: Final = 0.01  # r_eff is cached per centimetre of sigma (rounded up: a shorter range)


class EffectiveRange:
    """r_eff(σ) of the trial's code (see the module docstring), saturating beyond σ*.

    Args:
        curve: the lateral range curve.
        threshold: the expected confidence an offset must exceed (the trial ran with 0.95).
        step_m: the offset grid (the planner's, cell_m / 4).
    """

    def __init__(self, curve: SensorCurve, threshold: float, step_m: float) -> None:
        self.curve = curve
        self.threshold = float(threshold)
        self.step_m = float(step_m)
        self._r: FloatArray = np.arange(0.0, curve.max_range_m + step_m, step_m)
        self._cache: dict[int, float | None] = {}
        self.sigma_limit_m, self.saturated_m = self._limit()

    def _raw(self, sigma_m: float) -> float | None:
        """The farthest passing offset at this sigma, or None when none passes."""
        key = math.ceil(max(sigma_m, 0.0) / _SIGMA_STEP_M - 1e-9)
        if key in self._cache:
            return self._cache[key]
        sig = key * _SIGMA_STEP_M
        if sig <= 0.0:
            expected = self._one_sided(self._r)
        else:
            u = np.linspace(-6.0 * sig, 6.0 * sig, _QUAD_POINTS)
            w = np.exp(-0.5 * (u / sig) ** 2)
            w /= w.sum()
            expected = self._one_sided(self._r[:, None] + u[None, :]) @ w
        ok = np.flatnonzero(expected > self.threshold)
        out = float(self._r[ok[-1]]) if ok.size else None
        self._cache[key] = out
        return out

    def _one_sided(self, y_m: FloatArray) -> FloatArray:
        out: FloatArray = np.where(y_m < 0.0, 0.5, self.curve(np.maximum(y_m, 0.0)))
        return out

    def _limit(self) -> tuple[float, float]:
        """σ* (the largest sigma with a passing offset, to a centimetre) and r_eff there."""
        if self._raw(0.0) is None:
            raise ValueError(
                f"no offset of the sensor curve {self.curve.name} reaches an expected confidence of {self.threshold}"
            )
        lo, hi = 0.0, 1.0
        while self._raw(hi) is not None and hi < 1e3:
            lo, hi = hi, 2.0 * hi
        while hi - lo > _SIGMA_STEP_M:
            mid = 0.5 * (lo + hi)
            if self._raw(mid) is None:
                hi = mid
            else:
                lo = mid
        r = self._raw(lo)
        assert r is not None
        return lo, r

    def __call__(self, sigma_m: float) -> float:
        """r_eff (m) for a pass with cross-track sigma ``sigma_m``."""
        if sigma_m >= self.sigma_limit_m:
            return self.saturated_m
        r = self._raw(sigma_m)
        return self.saturated_m if r is None else r

    def many(self, sigma_m: npt.ArrayLike) -> FloatArray:
        """r_eff of each sigma (any shape)."""
        s = np.asarray(sigma_m, dtype=np.float64)
        flat = np.array([self(float(x)) for x in s.ravel()])
        out: FloatArray = flat.reshape(s.shape)
        return out


class EffectiveRangeRule:
    """Paper mode's track placement: per row, r_eff beyond the covered edge (see the module docstring).

    Args:
        effective_range: r_eff(σ).
        completion_value: the mean confidence at which a cell counts as covered (the trial: 0.99).
    """

    def __init__(self, effective_range: EffectiveRange, completion_value: float) -> None:
        self.reff = effective_range
        self.completion_value = float(completion_value)

    def covered(self, mean_confidence: FloatArray) -> npt.NDArray[np.bool_]:
        """Cells whose mean confidence reaches the completion value."""
        out: npt.NDArray[np.bool_] = mean_confidence >= self.completion_value - 1e-6
        return out

    def edges(self, v_m: FloatArray, covered: npt.NDArray[np.bool_], row_start: IntArray, v_min: float) -> FloatArray:
        """Per row, the covered edge: the far side of the outermost covered cell (``v_min`` when none).

        Args:
            v_m, covered: (n,) per cell, grouped by row and ascending in v within a row (cell centres).
            row_start: (n_rows + 1,) index of each row's first cell, then n.
            v_min: the workspace's near edge.
        """
        half = 0.5 * self._cell(v_m, row_start)
        top = np.maximum.reduceat(np.where(covered, v_m + half, -np.inf), row_start[:-1])
        out: FloatArray = np.where(np.isfinite(top), np.maximum(top, v_min), v_min)
        return out

    @staticmethod
    def _cell(v_m: FloatArray, row_start: IntArray) -> float:
        d = np.diff(v_m)
        d = d[d > 1e-9]
        return float(d.min()) if d.size else 1.0

    def offsets(
        self,
        v_m: FloatArray,
        mean_confidence: FloatArray,
        row_start: IntArray,
        u_rows_m: FloatArray,
        sigma_rows_m: FloatArray,
        v_min: float,
        row_mask: npt.NDArray[np.bool_] | None = None,
    ) -> FloatArray:
        """Per row, the leg's offset: covered edge + r_eff(σ of the row); NaN where the covered edge is past
        the row's last cell centre, or outside ``row_mask``.

        The covered edge of a row is the median of the rows' edges within :data:`LOOK_AHEAD_M` of it along
        track. The trial's controller steered on the edge at one point that far ahead, with a proportional
        gain, so a single row whose edge lies short (a row the 0.5 m stepping crossed once instead of twice)
        moved its track by a fraction of that for a moment; held to every row's edge, a leg would dip for
        each such row.

        Args:
            v_m, mean_confidence: (n,) per cell, grouped by row, ascending v within a row.
            row_start: (n_rows + 1,) index of each row's first cell, then n.
            u_rows_m: (n_rows,) along-track centre of each row, ascending.
            sigma_rows_m: (n_rows,) cross-track sigma of the pass at each row.
            v_min: the workspace's near edge (counts as covered).
            row_mask: (n_rows,) rows to consider (default all).
        """
        cov = self.covered(mean_confidence)
        edge = _running_median(u_rows_m, self.edges(v_m, cov, row_start, v_min), LOOK_AHEAD_M)
        top = np.maximum.reduceat(v_m, row_start[:-1])
        left = edge < top  # the row has cells beyond its covered edge
        if row_mask is not None:
            left &= row_mask
        out: FloatArray = np.where(left, edge + self.reff.many(sigma_rows_m), np.nan)
        return out


def _running_median(u_m: FloatArray, x: FloatArray, half_width_m: float) -> FloatArray:
    """Median of ``x`` over the samples within ``half_width_m`` of each (``u_m`` ascending)."""
    lo = np.searchsorted(u_m, u_m - half_width_m - 1e-9, side="left")
    hi = np.searchsorted(u_m, u_m + half_width_m + 1e-9, side="right")
    out: FloatArray = running_median(np.ascontiguousarray(x, dtype=np.float64), lo.astype(np.int64), hi.astype(np.int64))
    return out


def paper_lawnmower_offsets(reff: EffectiveRange, v_min: float, v_max: float, sigma_m: float) -> list[float]:
    """A paper-mode lawnmower: tracks r_eff(σ) from the near edge and 2 r_eff(σ) apart, as long as the next
    one lies inside the far edge (the trial's planner stopped the same way: after the leg for which the next
    track would lie beyond the far edge)."""
    r = reff(sigma_m)
    out = [v_min + r]
    while out[-1] + 2.0 * r <= v_max + 1e-9 and len(out) < 10000:
        out.append(out[-1] + 2.0 * r)
    return out
