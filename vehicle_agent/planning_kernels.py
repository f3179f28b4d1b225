"""The planners' compiled kernels (numba): the spacing search, the rate-limited envelope, a leg's vertices.

:meth:`vehicle_agent.spacing.SpacingRule.offsets` searches, for every row at once, a grid of candidate
offsets (r rows × k candidates) against the row's cells from the frontier on (m per row). Written as array
expressions that is an (r, k, m) tensor per test; these loops compute the same comparisons, in the same
floating-point order, cell by cell, and stop at a row's first cell that decides. The array form they
replace is kept in ``tests/unit/vehicle_agent/test_spacing.py`` as the reference they are checked against.
:func:`envelope_sweeps` and :func:`window_bounds` are the loops of :func:`vehicle_agent.spacing.lipschitz_envelope`
and of the adaptive planner's polyline vertices, unchanged but compiled.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["envelope_sweeps", "feasible_candidates", "nadir_open", "row_searchsorted", "running_median", "window_bounds"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

_EPS = 1e-9  # the tolerance of every comparison of the spacing search (as in vehicle_agent.spacing)


@njit(cache=True, nogil=True)
def feasible_candidates(
    cand: FloatArray,
    vc: FloatArray,
    sel: BoolArray,
    t: FloatArray,
    gap_req: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    out: BoolArray,
) -> None:
    """out[i, j]: candidate j of row i closes the frontier.

    That is: no cell c_i of the row that must be covered (``sel[i, c_i]``, at ``delta = cand[i, j] - vc[i, c_i]``
    of at least its nadir gap ``gap_req[i, c_i]``) lies outside every level-set interval shrunk by its
    Theorem 1 margin, ``[lo[q] + t[i, c_i], hi[q] - t[i, c_i]]``.

    Args:
        cand: (r, k) candidate offsets; vc, sel, t, gap_req: (r, m) per cell; lo, hi: (n,) the intervals.
        out: (r, k) written.
    """
    r, k = cand.shape
    m = vc.shape[1]
    nq = lo.shape[0]
    for i in range(r):
        for j in range(k):
            c = cand[i, j]
            ok = True
            for c_i in range(m):
                if not sel[i, c_i]:
                    continue
                d = c - vc[i, c_i]
                if not d >= gap_req[i, c_i] - _EPS:
                    continue
                tl = t[i, c_i]
                hit = False
                for q in range(nq):
                    if d >= lo[q] + tl - _EPS and d <= hi[q] - tl + _EPS:
                        hit = True
                        break
                if not hit:
                    ok = False
                    break
            out[i, j] = ok


@njit(cache=True, nogil=True)
def nadir_open(cand: FloatArray, v: FloatArray, still: BoolArray, gap: FloatArray, out: BoolArray) -> None:
    """out[i, j]: some cell c_i with ``still[i, c_i]`` lies inside candidate j's own nadir band,
    ``|cand[i, j] - v[i, c_i]| < gap[i]``.

    Args:
        cand: (r, k); v, still: (r, m); gap: (r,); out: (r, k) written.
    """
    r, k = cand.shape
    m = v.shape[1]
    for i in range(r):
        g = gap[i] - _EPS
        for j in range(k):
            c = cand[i, j]
            hit = False
            for c_i in range(m):
                if still[i, c_i] and abs(c - v[i, c_i]) < g:
                    hit = True
                    break
            out[i, j] = hit


@njit(cache=True, nogil=True)
def row_searchsorted(v: FloatArray, starts: IntArray, ends: IntArray, t: FloatArray) -> IntArray:
    """Per row i, the index into ``v`` of the first cell of ``v[starts[i]:ends[i]]`` above ``t[i]``
    (``np.searchsorted(..., side="right")`` of each row's ascending slice, plus its start)."""
    n = starts.shape[0]
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        a, b = starts[i], ends[i]
        out[i] = np.searchsorted(v[a:b], t[i], side="right") + a
    return out


@njit(cache=True, nogil=True)
def envelope_sweeps(w: FloatArray, du: FloatArray) -> None:
    """In place, ``w[i] = min(w[i], w[i - 1] + du[i - 1])`` forward, then ``min(w[i], w[i + 1] + du[i])`` back
    (Python's ``min``: the second only where it is smaller)."""
    n = w.shape[0]
    for i in range(1, n):
        x = w[i - 1] + du[i - 1]
        if x < w[i]:
            w[i] = x
    for i in range(n - 2, -1, -1):
        x = w[i + 1] + du[i]
        if x < w[i]:
            w[i] = x


@njit(cache=True, nogil=True)
def window_bounds(ur: FloatArray, up: FloatArray, lo: FloatArray, ku: FloatArray, out: FloatArray) -> None:
    """Per vertex j, the smallest ``up`` and the largest ``lo`` of the rows ``ur`` within
    ``[ku[j - 1], ku[j + 1]]`` (clamped at the ends, 1e-9 of slack), and ``out[j]`` the larger of the two.

    Every window holds at least one row (the vertices span the rows). Python's ``min`` / ``max`` order:
    the first value unless a later one is strictly smaller (larger).
    """
    n = ku.shape[0]
    for j in range(n):
        a = ku[max(j - 1, 0)] - _EPS
        b = ku[min(j + 1, n - 1)] + _EPS
        i0 = np.searchsorted(ur, a, side="left")
        i1 = np.searchsorted(ur, b, side="right")
        if i1 <= i0:
            raise ValueError("a polyline vertex with no row within its window")
        m_up = up[i0]
        m_lo = lo[i0]
        for i in range(i0 + 1, i1):
            if up[i] < m_up:
                m_up = up[i]
            if lo[i] > m_lo:
                m_lo = lo[i]
        out[j] = m_lo if m_lo > m_up else m_up


@njit(cache=True, nogil=True)
def running_median(x: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """``np.median(x[lo[i]:hi[i]])`` for each i (NaN for a window with a NaN), in one compiled loop."""
    out = np.empty(lo.shape[0])
    for i in range(lo.shape[0]):
        a, b = lo[i], hi[i]
        w = np.sort(x[a:b])
        n = b - a
        if n == 0 or np.isnan(w[n - 1]):  # np.sort puts NaN last
            out[i] = np.nan
        elif n % 2 == 1:
            out[i] = w[n // 2]
        else:
            out[i] = (w[n // 2 - 1] + w[n // 2]) / 2.0
    return out
