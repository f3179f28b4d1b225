"""Lemma 1: the distribution of one reading's coverage level W̆ for a cell at uncertain cross-track range.

A reading from a pose with Gaussian belief puts a cell at cross-track range Y ~ N(mu_y, sigma_y²). For each
confidence level w_k, P(W̆ >= w_k) = P(Y ∈ {y : P(|y|) >= w_k}), a sum of Gaussian CDF differences over
the level set's intervals (:meth:`SingleReadingModel.exact`).

For a fixed sigma_y the vector P(W̆ >= w_k) is a function of |mu_y| alone, so it is tabulated once per
sigma on a log-spaced sigma grid (ratio ``sigma_ratio``) and a mu grid whose step is at most sigma/8; a
lookup blends the two neighbouring sigma slices into one table per reading, then interpolates linearly in
|mu|. The tables are built lazily, on first use of a sigma slice. ``tests/unit`` bound the lookup's error
against :meth:`exact`.

The coverage engine's compiled kernels read the same slices from one flat array (:class:`KernelTables`) and
do the blend per cell (:func:`lookup_level`), in the same float32 operations as :meth:`table_for` and
:func:`interpolate_rows`, so both paths give the same values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit
from scipy.special import ndtr

from fleet.config import Config
from vehicle_agent.sensor_curve import SensorCurve

__all__ = [
    "ConfidenceLevels",
    "KernelTables",
    "SingleReadingModel",
    "blend_rows",
    "lookup_level",
    "slice_index",
    "table_at",
    "table_blend",
    "table_rows",
]

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]


class ConfidenceLevels:
    """The discrete confidence levels w_1 < ... < w_K in (0.5, 1] on which distributions are kept.

    Uniform steps of 0.5/K, with the level nearest to ``w_th`` moved onto ``w_th`` exactly, so that the
    completion criterion P(W >= w_th) is read off a level without interpolation.
    """

    def __init__(self, count: int, w_th: float) -> None:
        w = np.linspace(0.5, 1.0, count + 1)[1:]
        i = int(np.argmin(np.abs(w - w_th)))
        w[i] = w_th
        if np.any(np.diff(w) <= 0):  # pragma: no cover - guarded by config validation
            raise ValueError("confidence levels must increase")
        self.w: FloatArray = w
        self.th_index = i
        self.count = count
        # Mean of a distribution given G_k = P(W >= w_k): the mass in [w_k, w_{k+1}) sits at its midpoint,
        # the mass at >= w_K at w_K, the mass below w_1 at 0.5 (so an untouched cell is exactly 0.5).
        mid = np.empty(count)
        mid[:-1] = 0.5 * (w[:-1] + w[1:])
        mid[-1] = w[-1]
        # E[W] = 0.5 (1 - G_1) + sum_k mid_k (G_k - G_{k+1}) = 0.5 + sum_k G_k (mid_k - mid_{k-1}), mid_0 = 0.5
        self.mean_weights: FloatArray = np.diff(np.concatenate(([0.5], mid)))

    def mean(self, g: npt.ArrayLike) -> FloatArray:
        """Mean confidence from P(W >= w_k) over the last axis."""
        return 0.5 + np.asarray(g, dtype=np.float64) @ self.mean_weights


class SingleReadingModel:
    """P(W̆ >= w_k | mu_y, sigma_y) for one reading, exactly and by table lookup.

    Not thread-safe (the lazily built tables); owned by one vehicle's estimator thread.
    """

    def __init__(
        self,
        curve: SensorCurve,
        levels: ConfidenceLevels,
        *,
        sigma_min_m: float = 0.05,
        sigma_max_m: float = 200.0,
        sigma_ratio: float = 1.05,
    ) -> None:
        self.curve = curve
        self.levels = levels
        self.sigma_min_m = sigma_min_m
        self.sigma_ratio = sigma_ratio
        self._log_ratio = math.log(sigma_ratio)
        self._n_sigma = math.ceil(math.log(sigma_max_m / sigma_min_m) / self._log_ratio) + 1
        self._intervals = [curve.symmetric_intervals(float(w)) for w in levels.w]
        self._slices: dict[int, tuple[float, F32Array]] = {}
        # Beyond the lowest level's level set no reading can raise any level.
        ends = [b for _, b in self._intervals[0] if math.isfinite(b)]
        self.max_range_m = max(ends) if ends else curve.max_range_m
        det_step = 1.0 / 256.0
        det_max = float(self.curve(np.arange(math.ceil(self.reach_m(0.0) / det_step) + 2) * det_step).max())
        reachable = [k for k, iv in enumerate(self._intervals) if iv]
        reachable += np.flatnonzero(det_max >= levels.w - 1e-12).tolist()  # columns of the deterministic table
        # Levels above the curve's maximum have empty level sets: P(W̆ >= w_k) is 0 for every reading, so
        # the map need not store them.
        self.stored_levels = max(reachable) + 1 if reachable else 1
        self._kernel: KernelTables | None = None

    @classmethod
    def from_config(cls, cfg: Config) -> SingleReadingModel:
        """The mission's reading model: its sensor curve on its ``coverage.levels`` above ``coverage.w_th``."""
        return cls(SensorCurve.from_config(cfg), ConfidenceLevels(cfg.coverage.levels, cfg.coverage.w_th))

    # ------------------------------------------------------------------------------------ exact

    def exact(self, mu_y_m: npt.ArrayLike, sigma_y_m: float) -> FloatArray:
        """Lemma 1, exactly: (n, K) array of P(W̆ >= w_k) for cross-track means ``mu_y_m`` (n,)."""
        mu = np.atleast_1d(np.asarray(mu_y_m, dtype=np.float64))
        out = np.zeros((mu.size, self.levels.count))
        if sigma_y_m <= 1e-9:
            return self.deterministic(mu)
        for k, intervals in enumerate(self._intervals):
            acc = np.zeros(mu.size)
            for a, b in intervals:
                hi = ndtr((b - mu) / sigma_y_m) if math.isfinite(b) else 1.0
                lo = ndtr((a - mu) / sigma_y_m) if math.isfinite(a) else 0.0
                acc += hi - lo
            out[:, k] = acc
        return np.clip(out, 0.0, 1.0)

    def deterministic(self, y_m: npt.ArrayLike) -> FloatArray:
        """sigma = 0: P(W̆ >= w_k) is 1 where P(|y|) >= w_k, else 0."""
        conf = self.curve(y_m)
        return (conf[:, None] >= self.levels.w[None, :] - 1e-12).astype(np.float64)

    # ------------------------------------------------------------------------------------ tables

    def reach_m(self, sigma_y_m: float) -> float:
        """Beyond this |mu_y| every P(W̆ >= w_k) is below 1e-6."""
        return self.max_range_m + 5.0 * max(sigma_y_m, 0.0) + 1.0

    def _slice(self, j: int) -> tuple[float, F32Array]:
        hit = self._slices.get(j)
        if hit is not None:
            return hit
        sigma = self.sigma_min_m * self.sigma_ratio**j
        step = 2.0 ** math.floor(math.log2(sigma / 8.0))
        step = min(max(step, 1.0 / 256.0), 0.25)
        n = math.ceil(self.reach_m(sigma) / step) + 2
        mu = np.arange(n) * step
        table = self.exact(mu, sigma).astype(np.float32)
        table[-1] = 0.0  # beyond reach
        self._slices[j] = (step, table)
        return step, table

    def table_for(self, sigma_y_m: float) -> tuple[float, F32Array]:
        """One (step_m, (n, K) table) over |mu| for this sigma, blended between the two nearest slices."""
        if sigma_y_m < self.sigma_min_m:
            return self._deterministic_table()
        x = math.log(sigma_y_m / self.sigma_min_m) / self._log_ratio
        j = min(math.floor(x), self._n_sigma - 2)
        s = min(max(x - j, 0.0), 1.0)
        step0, t0 = self._slice(j)
        step1, t1 = self._slice(j + 1)
        if step1 != step0:  # slice j+1 is on a coarser grid: resample slice j onto it
            ratio = round(step1 / step0)
            t0 = t0[::ratio]
        n = min(t0.shape[0], t1.shape[0])
        blended = (1.0 - s) * t0[:n] + s * t1[:n]
        return max(step0, step1), blended.astype(np.float32, copy=False)

    def _deterministic_table(self) -> tuple[float, F32Array]:
        hit = self._slices.get(-1)
        if hit is None:
            step = 1.0 / 256.0
            n = math.ceil(self.reach_m(0.0) / step) + 2
            hit = (step, self.deterministic(np.arange(n) * step).astype(np.float32))
            self._slices[-1] = hit
        return hit

    @property
    def n_sigma(self) -> int:
        """Number of sigma slices on the log grid."""
        return self._n_sigma

    def kernel_tables(self, slices: Sequence[int] | npt.NDArray[np.int64] = ()) -> KernelTables:
        """The flat tables for the compiled kernels, with the blend of every slice in ``slices`` built.

        Slice ``j`` (from :func:`slice_index`) is row block ``j + 1`` and blends with ``j + 1``; ``j = -1``
        is the deterministic table, block 0.
        """
        if self._kernel is not None and len(slices) == 0:
            return self._kernel
        need: set[int] = set()
        for j in np.unique(np.asarray(slices, dtype=np.int64)).tolist():
            need |= {-1} if j < 0 else {j, j + 1}
        missing = [j for j in sorted(need) if j not in self._slices]
        if self._kernel is None or missing or not need <= self._kernel.built:
            for j in missing:
                if j < 0:
                    self._deterministic_table()
                else:
                    self._slice(j)
            self._kernel = KernelTables.build(self)
            # One copy of each slice: the model's own lookups read the flat array too.
            for j in list(self._slices):
                o, r = int(self._kernel.offset[j + 1]), int(self._kernel.rows[j + 1])
                self._slices[j] = (self._slices[j][0], self._kernel.flat[o : o + r])
        return self._kernel

    def lookup(self, mu_y_m: npt.ArrayLike, sigma_y_m: float) -> F32Array:
        """P(W̆ >= w_k) by table: (n, K) float32 for cross-track means ``mu_y_m`` (n,)."""
        step, table = self.table_for(sigma_y_m)
        return interpolate_rows(table, step, np.abs(np.asarray(mu_y_m, dtype=np.float64)))

    def threshold_prob(self, mu_y_m: npt.ArrayLike, sigma_y_m: float) -> FloatArray:
        """P(W̆ >= w_th) only, exactly, for the planner."""
        mu = np.atleast_1d(np.asarray(mu_y_m, dtype=np.float64))
        if sigma_y_m <= 1e-9:
            return (self.curve(mu) >= self.levels.w[self.levels.th_index] - 1e-12).astype(np.float64)
        acc = np.zeros(mu.size)
        for a, b in self._intervals[self.levels.th_index]:
            acc += ndtr((b - mu) / sigma_y_m) - ndtr((a - mu) / sigma_y_m)
        return np.clip(acc, 0.0, 1.0)


def interpolate_rows(table: F32Array, step: float, x: FloatArray) -> F32Array:
    """Linear interpolation of table rows at positions x/step (clamped to the last row)."""
    idx = x / step
    last = table.shape[0] - 1
    i0 = np.minimum(idx.astype(np.int64), last - 1)
    f = np.clip(idx - i0, 0.0, 1.0).astype(np.float32)[:, None]
    lo = table[i0]
    hi = table[i0 + 1]
    out: F32Array = lo + (hi - lo) * f
    beyond = idx >= last
    if np.any(beyond):
        out[beyond] = 0.0
    return out


@dataclass(frozen=True)
class KernelTables:
    """Every built slice of a :class:`SingleReadingModel` in one array, for the compiled kernels.

    Attributes:
        flat: (rows, K) float32, the slices one after the other.
        offset: (n_sigma + 1,) first row of block ``j + 1`` (slice j; block 0 deterministic), -1 if unbuilt.
        rows: (n_sigma + 1,) rows of each block.
        step_m: (n_sigma + 1,) mu step of each block.
        sigma_min_m, log_ratio, n_sigma: the sigma grid (as in :meth:`SingleReadingModel.table_for`).
        built: slice indices present (-1: the deterministic table).
    """

    flat: F32Array
    offset: npt.NDArray[np.int64]
    rows: npt.NDArray[np.int64]
    step_m: npt.NDArray[np.float64]
    sigma_min_m: float
    log_ratio: float
    n_sigma: int
    built: frozenset[int]

    @classmethod
    def build(cls, model: SingleReadingModel) -> KernelTables:
        n = model.n_sigma + 1
        offset = np.full(n, -1, dtype=np.int64)
        rows = np.zeros(n, dtype=np.int64)
        step = np.ones(n)
        parts = []
        at = 0
        for j, (st, table) in sorted(model._slices.items()):
            offset[j + 1], rows[j + 1], step[j + 1] = at, table.shape[0], st
            parts.append(table)
            at += table.shape[0]
        k = model.levels.count
        flat = np.ascontiguousarray(np.concatenate(parts, axis=0) if parts else np.zeros((0, k)), dtype=np.float32)
        built = frozenset(model._slices)
        return cls(flat, offset, rows, step, model.sigma_min_m, model._log_ratio, model.n_sigma, built)


@njit(cache=True, nogil=True)
def slice_index(sigma_y_m: float, sigma_min_m: float, log_ratio: float, n_sigma: int) -> tuple[int, float]:
    """(j, s) of :meth:`SingleReadingModel.table_for`: blend slices j and j + 1 with weight s; j = -1: deterministic."""
    if sigma_y_m < sigma_min_m:
        return -1, 0.0
    x = math.log(sigma_y_m / sigma_min_m) / log_ratio
    j = min(math.floor(x), n_sigma - 2)
    s = min(max(x - j, 0.0), 1.0)
    return j, s


@njit(cache=True, nogil=True)
def table_blend(
    offset: npt.NDArray[np.int64], rows: npt.NDArray[np.int64], step_m: npt.NDArray[np.float64], j: int, s: float,
) -> tuple[int, int, int, int, float, np.float32, np.float32]:
    """The blend of slices j and j + 1 with weight s, as :meth:`SingleReadingModel.table_for` makes it.

    Returns (first row of the lower slice, of the upper one, row stride of the lower one, last row of the
    blended table, its mu step, weights a = 1 - s and b = s). The deterministic table (j = -1) is the blend
    of itself with weights 1 and 0, which is exact.
    """
    if j < 0:
        return offset[0], offset[0], 1, rows[0] - 1, step_m[0], np.float32(1.0), np.float32(0.0)
    o0, n0, st0 = offset[j + 1], rows[j + 1], step_m[j + 1]
    o1, n1, st1 = offset[j + 2], rows[j + 2], step_m[j + 2]
    ratio = 1
    if st1 != st0:  # slice j + 1 is on a coarser grid: slice j is read every ratio rows
        ratio = round(st1 / st0)
    n = min((n0 + ratio - 1) // ratio, n1)
    return o0, o1, ratio, n - 1, max(st0, st1), np.float32(1.0 - s), np.float32(s)


@njit(cache=True, nogil=True)
def table_at(
    blend: tuple[int, int, int, int, float, np.float32, np.float32], abs_mu_m: float,
) -> tuple[bool, int, int, int, int, np.float32, np.float32, np.float32]:
    """Where P(W̆ >= w_k) at |mu| comes from in the flat table, for a :func:`table_blend`.

    Returns (inside the table, rows p, q of the lower slice and r, t of the upper one, weights a, b, f):
    the value is ``lo + (hi - lo) f`` with ``lo = a p + b r`` and ``hi = a q + b t`` (:func:`blend_rows`),
    the same float32 operations, in the same order, as :meth:`SingleReadingModel.table_for` followed by
    :func:`interpolate_rows`.
    """
    o0, o1, ratio, last, st, a, b = blend
    idx = abs_mu_m / st
    if idx >= last:
        return False, 0, 0, 0, 0, a, b, np.float32(0.0)
    i0 = min(int(idx), last - 1)
    f = np.float32(min(max(idx - i0, 0.0), 1.0))
    r0 = o0 + i0 * ratio
    return True, r0, r0 + ratio, o1 + i0, o1 + i0 + 1, a, b, f


@njit(cache=True, nogil=True)
def table_rows(
    offset: npt.NDArray[np.int64], rows: npt.NDArray[np.int64], step_m: npt.NDArray[np.float64],
    j: int, s: float, abs_mu_m: float,
) -> tuple[bool, int, int, int, int, np.float32, np.float32, np.float32]:
    """:func:`table_at` of :func:`table_blend` (j, s)."""
    return table_at(table_blend(offset, rows, step_m, j, s), abs_mu_m)


@njit(cache=True, nogil=True)
def blend_rows(
    p: F32Array, q: F32Array, r: F32Array, t: F32Array, a: np.float32, b: np.float32, f: np.float32, out: F32Array
) -> None:
    """out_k = lo + (hi - lo) f, lo = a p_k + b r_k, hi = a q_k + b t_k (float32), for k < len(out)."""
    for k in range(out.shape[0]):
        lo = a * p[k] + b * r[k]
        hi = a * q[k] + b * t[k]
        out[k] = lo + (hi - lo) * f


@njit(cache=True, nogil=True)
def lookup_level(
    flat: F32Array, offset: npt.NDArray[np.int64], rows: npt.NDArray[np.int64], step_m: npt.NDArray[np.float64],
    j: int, s: float, abs_mu_m: float, out: F32Array,
) -> bool:
    """P(W̆ >= w_k) into ``out`` (K',) at |mu| for blend (j, s); False (``out`` untouched) beyond the table."""
    ok, p, q, r, t, a, b, f = table_rows(offset, rows, step_m, j, s, abs_mu_m)
    if ok:
        blend_rows(flat[p], flat[q], flat[r], flat[t], a, b, f, out)
    return ok
