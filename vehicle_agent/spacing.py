"""The track-spacing rule shared by all planners: how far the next pass may go and still close the frontier.

Rows and frontier. A row is a strip of cells one cell wide across track (one u-bin); its frontier is its
smallest uncovered v. A pass at offset v with cross-track sigma σ credits each cell P̆(|v_c − v|, σ),
combined by MAX, ``P_new = 1 − (1 − P_old)(1 − P̆)``. v*(row) is the largest v, on a grid of cell_m/4,
such that every uncovered cell between the frontier and the pass's own nadir gap reaches P2 (paper eq. 47;
the planners subtract the path-tracking bound η). Each pass leaves its nadir for the next one: what a pass
sees ahead of itself is not credited for planning (the next pass must cover everything from this pass's
nadir to its own anyway). With the field curve, η = 1 m and σ = 0 the tracks are 20.0 m apart (the band
[1.32, 22.33] m less the nadir and η), and the last one may lie beyond the far edge.

The pass credit P̆ is, by default, the Theorem 1 bound of the paper rather than Lemma 1 itself:
P̆ = Φ_N(r_min) = 2Φ(d/σ) − 1 for a cell whose mean range lies inside the level set {y : P(|y|) ≥ w_th}
at distance d from its border, 0 outside; a lower bound of Lemma 1's P(W̆ ≥ w_th) (eq. 29). Why: with
P2 = 0.5 Lemma 1 is a median criterion. Its swath edge hardly moves with σ (22.3 m from σ = 0 to
σ = 8 m), and from σ ≈ 2 m on it credits the nadir (0.79 at σ = 5 m) although every pass surely leaves a
2.6 m gap somewhere near it; the level set is not convex there, so Theorem 1 gives no guarantee. Planned
with Lemma 1 the spacing would grow with σ. With Theorem 1 a fresh cell is covered by one pass inside
[1.32 + ασ, 22.33 − ασ], α = Φ⁻¹((1 + P2)/2) = 0.674, and the spacing falls with σ (20.0 m at σ = 0,
17.75 m at 3 m, 16.25 m at 5 m, 12.5 m at 10 m; partial credits of two passes combine by MAX).
``credit="lemma1"`` selects the literal Lemma 1 credit.

:func:`lipschitz_envelope` turns per-row limits into a track the vehicle can follow: the largest profile
below every row's limit whose slope stays within a rate (the adaptive planner's 0.1 m per m).

No I/O; :class:`SpacingRule` caches nadir gaps per sigma and is otherwise stateless.
"""

from __future__ import annotations

import math
from typing import Final, Literal

import numpy as np
import numpy.typing as npt
from scipy.special import ndtr, ndtri

from vehicle_agent.planning_kernels import envelope_sweeps, feasible_candidates, nadir_open, row_searchsorted
from vehicle_agent.reading_model import SingleReadingModel

__all__ = [
    "COVERED_TOL",
    "MAX_LEGS",
    "CreditKind",
    "SpacingObjective",
    "SpacingRule",
    "lipschitz_envelope",
    "nominal_track_offsets",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
CreditKind = Literal["theorem1", "lemma1"]
SpacingObjective = Literal["farthest", "frontier"]

COVERED_TOL: Final = 1e-5  # the map stores P as uint16; CoverageMap.covered_grid allows half a step
MAX_LEGS: Final = 10000
_SIGMA_ZERO_M: Final = 1e-9  # below this a pass is planned as exact


class SpacingRule:
    """The track-spacing rule (see the module docstring).

    Args:
        model: the single-reading model (sensor curve and confidence levels; w_th is its threshold level).
        p2: the per-cell coverage probability P2.
        cell_m: cell size; the offset search grid is cell_m / 4.
        credit: ``"theorem1"`` (default, the robust Theorem 1 bound) or ``"lemma1"`` (Lemma 1 itself).
        objective: which feasible offset v*(row) is: ``"farthest"`` (default), the largest; ``"frontier"``,
            the largest, or, if one within two nadir gaps below it has no uncovered cell in its own nadir
            band, the largest such one. With flown passes credited on both sides, a pass whose nadir a
            previous pass's far side covers leaves nothing behind, and the frontier moves past its own far
            side instead of stopping at its nadir (theorem1 credit only; lemma1 keeps the farthest).
    """

    def __init__(
        self,
        model: SingleReadingModel,
        *,
        p2: float,
        cell_m: float,
        credit: CreditKind = "theorem1",
        objective: SpacingObjective = "farthest",
    ) -> None:
        self.model = model
        self.p2 = p2
        self.cell_m = cell_m
        self.step_m = cell_m / 4.0
        self.credit_kind: CreditKind = credit
        self.objective: SpacingObjective = objective
        w_th = float(model.levels.w[model.levels.th_index])
        self.intervals: list[tuple[float, float]] = model.curve.symmetric_intervals(w_th)
        ends = [b for _, b in self.intervals if math.isfinite(b)]
        self.reach_m = max(ends) if ends else model.max_range_m  # beyond it a pass credits nothing
        self._lo = np.array([a for a, _ in self.intervals], dtype=np.float64)  # the intervals, for the kernels
        self._hi = np.array([b for _, b in self.intervals], dtype=np.float64)
        self.alpha = float(ndtri(0.5 * (1.0 + p2)))  # Theorem 1: Φ_N(α) = P2 in one dimension
        self._gap_cache: dict[tuple[float, float], float] = {}

    @property
    def single_pass_sigma_limit_m(self) -> float:
        """The sigma beyond which no single pass brings any cell to P2 (the Theorem 1 band closes; m).

        For ``lemma1`` credit there is none (inf): Lemma 1's swath edge is a median and hardly moves.
        """
        if self.credit_kind != "theorem1":
            return math.inf
        widest = max(b - max(a, 0.0) for a, b in self.intervals)
        return widest / (2.0 * self.alpha)

    # -------------------------------------------------------------------------------- one pass

    def credit(self, delta_m: npt.ArrayLike, sigma_m: float) -> FloatArray:
        """P̆ of cells at cross-track distance ``delta_m`` (any shape) from a pass with sigma ``sigma_m``."""
        x = np.abs(np.asarray(delta_m, dtype=np.float64))
        if self.credit_kind == "lemma1":
            return self.model.threshold_prob(x.ravel(), sigma_m).reshape(x.shape)
        d = np.full(x.shape, -np.inf)
        for a, b in self.intervals:
            np.maximum(d, np.minimum(x - a, b - x), out=d)
        if sigma_m <= _SIGMA_ZERO_M:
            return (d >= -1e-12).astype(np.float64)
        out: FloatArray = np.where(d > 0.0, 2.0 * ndtr(d / sigma_m) - 1.0, 0.0)
        return out

    def nadir_gap_m(self, sigma_m: float, p: float | None = None) -> float:
        """Half-width of the band around a pass's nadir it leaves below ``p`` (default P2) on its own (m).

        If no range reaches ``p`` in one pass (very large sigma), the range of the largest credit instead, so
        that a pass still puts the frontier where it helps most.
        """
        level = self.p2 if p is None else max(float(p), self.p2)
        # Cached per sigma rounded up to a millimetre (a slightly wider gap; keeps the cache bounded).
        key = (math.ceil(max(sigma_m, 0.0) * 1000.0 - 1e-6) / 1000.0, level)
        hit = self._gap_cache.get(key)
        if hit is not None:
            return hit
        sig = key[0]
        if self.credit_kind == "theorem1":
            best = float(self._theorem1_gaps(np.array([sig]), level)[0])
        else:
            y = np.arange(0.0, self.reach_m + 1.0, 1.0 / 64.0)
            c = self.credit(y, sig)
            ok = np.flatnonzero(c >= level - 1e-9)
            best = float(y[ok[0]]) if ok.size else float(y[int(np.argmax(c))])
        self._gap_cache[key] = best
        return best

    def nadir_gaps_m(self, sigma_m: FloatArray, p: float | None = None) -> FloatArray:
        """:meth:`nadir_gap_m` of every sigma of ``sigma_m`` (any shape): the same values, computed at once
        for the Theorem 1 credit; NaN sigmas give NaN."""
        s_in = np.asarray(sigma_m, dtype=np.float64)
        if self.credit_kind != "theorem1":
            flat = [self.nadir_gap_m(float(x), p) if math.isfinite(x) else math.nan for x in s_in.ravel()]
            return np.array(flat, dtype=np.float64).reshape(s_in.shape)
        level = self.p2 if p is None else max(float(p), self.p2)
        sig = np.ceil(np.maximum(s_in, 0.0) * 1000.0 - 1e-6) / 1000.0  # the scalar cache's key
        out: FloatArray = np.where(np.isnan(s_in), np.nan, self._theorem1_gaps(sig, level))
        return out

    def _theorem1_gaps(self, sig: FloatArray, level: float) -> FloatArray:
        """Theorem 1's nadir gap at ``level`` for sigmas already rounded to the cache's millimetre."""
        s = float(ndtri(0.5 * (1.0 + level))) * sig
        best = np.full(s.shape, np.inf)
        for a, b in self.intervals:
            lo, hi = np.maximum(a + s, 0.0), b - s
            best = np.where(lo <= hi + 1e-12, np.minimum(best, lo), best)
        widest = max(self.intervals, key=lambda ab: ab[1] - max(ab[0], 0.0))
        out: FloatArray = np.where(np.isfinite(best), best, max(0.5 * (widest[0] + widest[1]), 0.0))
        return out

    def behind_credit(self, delta_m: npt.ArrayLike, sigma_m: float) -> FloatArray:
        """The credit a flown pass keeps for planning: only on its side toward the frontier.

        Args:
            delta_m: signed cross-track offsets of cells from the track, v_c − v (m, any shape).
            sigma_m: the pass's cross-track sigma.
        """
        d = np.asarray(delta_m, dtype=np.float64)
        out: FloatArray = np.where(d < 0.0, self.credit(d, sigma_m), 0.0)
        return out

    def behind_credit_cells(self, delta_m: FloatArray, sigma_m: FloatArray) -> FloatArray:
        """:meth:`behind_credit` with a sigma per cell: ``delta_m`` and ``sigma_m`` both (n,)."""
        d = np.asarray(delta_m, dtype=np.float64)
        res: FloatArray = np.where(d < 0.0, self.credit_cells(d, sigma_m), 0.0)
        return res

    def credit_cells(self, delta_m: FloatArray, sigma_m: FloatArray) -> FloatArray:
        """:meth:`credit` (both sides of the pass) with a sigma per cell: ``delta_m`` and ``sigma_m`` both (n,)."""
        d = np.asarray(delta_m, dtype=np.float64)
        s = np.asarray(sigma_m, dtype=np.float64)
        if self.credit_kind != "theorem1":
            out = np.zeros(d.shape)
            key = np.round(s, 2)  # Lemma 1 is evaluated per sigma: group them on a 1 cm grid
            for k in np.unique(key):
                sel = key == k
                out[sel] = self.credit(d[sel], float(k))
            return out
        x = np.abs(d)
        dist = np.full(x.shape, -np.inf)
        for a, b in self.intervals:
            np.maximum(dist, np.minimum(x - a, b - x), out=dist)
        exact = s <= _SIGMA_ZERO_M
        with np.errstate(divide="ignore", invalid="ignore"):
            soft = np.where(dist > 0.0, 2.0 * ndtr(dist / np.where(exact, 1.0, s)) - 1.0, 0.0)
        credit: FloatArray = np.where(exact, (dist >= -1e-12).astype(np.float64), soft)
        return credit

    def apply(self, v_cells_m: FloatArray, p: FloatArray, v_track_m: float, sigma_m: float) -> FloatArray:
        """Planning P(W >= w_th) of cells after a pass at ``v_track_m`` (MAX combination, behind only)."""
        g = self.behind_credit(v_cells_m - v_track_m, sigma_m)
        out: FloatArray = 1.0 - (1.0 - p) * (1.0 - g)
        return out

    # -------------------------------------------------------------------------------- offsets

    def row_offset(
        self,
        v_m: FloatArray,
        p: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        sigma_m: float,
        target: FloatArray | None = None,
    ) -> float:
        """v*(row): the largest offset on the search grid whose pass closes this row's frontier.

        Args:
            v_m: (m,) cross-track offsets of the row's cells, ascending.
            p: (m,) their P(W >= w_th) as the planner sees it.
            uncovered: (m,) bool, True for the cells the pass may have to cover; at least one.
            sigma_m: cross-track sigma of the pass at this row.
            target: (m,) the probability each cell must reach (default P2 everywhere; see :meth:`offsets`).
        """
        unc = np.asarray(uncovered, dtype=bool)
        f = float(v_m[unc][0])
        gap = self.nadir_gap_m(sigma_m)
        k0 = math.floor(f / self.step_m + 1e-9)
        k1 = math.ceil((f + self.reach_m) / self.step_m) + 1
        cand = np.arange(k0, k1 + 1, dtype=np.float64) * self.step_m
        sel = unc & (v_m <= cand[-1] - gap + 1e-9)
        if not np.any(sel):
            return float(cand[-1])
        vc = v_m[sel]
        need = self._need(p[sel], None if target is None else target[sel])
        delta = cand[:, None] - vc[None, :]
        gaps: FloatArray | float = gap
        if target is not None:  # a cell asked more of is left for the next pass over a wider nadir band
            gaps = np.array([self.nadir_gap_m(sigma_m, float(t)) for t in target[sel]])[None, :]
        required = delta >= gaps - 1e-9
        ok = ~required | self._reaches(delta, sigma_m, need)
        feasible = np.flatnonzero(ok.all(axis=1))
        return float(cand[feasible[-1]]) if feasible.size else f

    def _reaches(self, delta: FloatArray, sigma_m: float, need: FloatArray) -> npt.NDArray[np.bool_]:
        """(k, m) credit(delta) >= need (m,), for delta >= 0."""
        if self.credit_kind != "theorem1":
            out: npt.NDArray[np.bool_] = self.credit(delta, sigma_m) >= need[None, :] - 1e-9
            return out
        # 2Φ(d/σ) − 1 >= need  <=>  d >= σ Φ⁻¹((1 + need)/2): a comparison per interval instead of a CDF.
        t = (
            (sigma_m * ndtri(0.5 * (1.0 + np.clip(need, 0.0, 1.0 - 1e-12))))[None, :]
            if sigma_m > 0.0
            else 0.0
        )
        ok = np.zeros(delta.shape, dtype=bool)
        for a, b in self.intervals:
            ok |= (delta >= a + t - 1e-9) & (delta <= b - t + 1e-9)
        return ok

    def offset(
        self,
        v_m: FloatArray,
        p: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        row_start: IntArray,
        sigma_rows_m: FloatArray,
        row_mask: npt.NDArray[np.bool_] | None = None,
        target: FloatArray | None = None,
    ) -> float | None:
        """min over rows of v*(row), or None when no row has an uncovered cell (arguments as :meth:`offsets`)."""
        per_row = self.offsets(v_m, p, uncovered, row_start, sigma_rows_m, row_mask, target)
        if not np.any(np.isfinite(per_row)):
            return None
        return float(np.nanmin(per_row))

    def offsets(
        self,
        v_m: FloatArray,
        p: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        row_start: IntArray,
        sigma_rows_m: FloatArray,
        row_mask: npt.NDArray[np.bool_] | None = None,
        target: FloatArray | None = None,
    ) -> FloatArray:
        """v*(row) of every row: (n_rows,), NaN for rows without an uncovered cell or outside ``row_mask``.

        Args:
            v_m, p, uncovered: (n,) per cell, grouped by row and ascending in v within a row.
            row_start: (n_rows + 1,) index of each row's first cell, then n.
            sigma_rows_m: (n_rows,) cross-track sigma of the pass at each row.
            row_mask: (n_rows,) rows to consider (default all).
            target: (n,) the probability each uncovered cell must reach, at least P2 (default P2 everywhere);
                the adaptive planner asks more where no other pass will come.
        """
        n_rows = row_start.size - 1
        out: FloatArray = np.full(n_rows, np.nan)
        if v_m.size == 0:
            return out
        first = np.minimum.reduceat(np.where(uncovered, v_m, np.inf), row_start[:-1])
        active = np.isfinite(first)
        if row_mask is not None:
            active &= row_mask
        rows = np.flatnonzero(active)
        if rows.size == 0:
            return out
        if self.credit_kind == "theorem1":
            out[rows] = self._row_offsets(v_m, p, uncovered, row_start, sigma_rows_m, rows, target)
            return out
        for r in rows.tolist():
            a, b = int(row_start[r]), int(row_start[r + 1])
            tgt = None if target is None else target[a:b]
            out[r] = self.row_offset(v_m[a:b], p[a:b], uncovered[a:b], float(sigma_rows_m[r]), tgt)
        return out

    def _need(self, p: FloatArray, target: FloatArray | None) -> FloatArray:
        """Credit one more pass must give cells at ``p`` to bring them to ``target`` (P2 if None), MAX rule."""
        t = np.full(p.shape, self.p2) if target is None else np.maximum(target, self.p2)
        out: FloatArray = 1.0 - (1.0 - t) / (1.0 - np.minimum(p, t - 1e-12))
        return out

    def _row_offsets(
        self,
        v_m: FloatArray,
        p: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        row_start: IntArray,
        sigma_rows_m: FloatArray,
        rows: IntArray,
        target: FloatArray | None = None,
    ) -> FloatArray:
        """:meth:`row_offset` of many rows at once (Theorem 1 credit): (r,) v* of ``rows``."""
        starts, ends = row_start[rows], row_start[rows + 1]
        # Index of each row's first uncovered cell.
        unc_idx = np.flatnonzero(uncovered)
        i0 = unc_idx[np.searchsorted(unc_idx, starts)]
        f = v_m[i0]
        sig = sigma_rows_m[rows].astype(np.float64)
        gap = self.nadir_gaps_m(sig)
        k0 = np.floor(f / self.step_m + 1e-9)
        n_cand = math.ceil(self.reach_m / self.step_m) + 2
        cand = (k0[:, None] + np.arange(n_cand + 1)[None, :]) * self.step_m  # (r, k)
        v_top = cand[:, -1] - gap + 1e-9
        # The cells each row's pass can be required to cover: from the frontier to v_top.
        i1 = row_searchsorted(v_m, starts, ends, v_top)
        width = int(max(int((i1 - i0).max()), 1))
        idx = i0[:, None] + np.arange(width)[None, :]
        valid = idx < i1[:, None]
        idx = np.minimum(idx, v_m.size - 1)
        vc = v_m[idx]
        sel = valid & uncovered[idx]
        need = self._need(p[idx], None if target is None else target[idx])
        t = sig[:, None] * ndtri(0.5 * (1.0 + np.clip(need, 0.0, 1.0 - 1e-12)))  # (r, m)
        if target is None:
            gap_req = np.repeat(gap[:, None], width, axis=1)
        else:  # a cell asked more of is left for the next pass over a wider nadir band
            tc = np.maximum(target[idx], self.p2)
            gap_req = np.empty(tc.shape)
            for level in np.unique(tc).tolist():
                g = self.nadir_gaps_m(sig, level)
                at = tc == level
                gap_req[at] = np.broadcast_to(g[:, None], tc.shape)[at]
        feasible = np.empty(cand.shape, dtype=bool)  # (r, k)
        feasible_candidates(np.ascontiguousarray(cand), vc, sel, t, gap_req, self._lo, self._hi, feasible)
        any_ok = feasible.any(axis=1)
        if self.objective == "frontier":
            pick = self._frontier_pick(v_m, uncovered, ends, i0, np.asarray(cand, dtype=np.float64), gap, feasible)
        else:
            pick = n_cand - np.argmax(feasible[:, ::-1], axis=1)
        out: FloatArray = np.where(any_ok, cand[np.arange(rows.size), pick], f)
        return out

    def _frontier_pick(
        self,
        v_m: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        ends: IntArray,
        i0: IntArray,
        cand: FloatArray,
        gap: FloatArray,
        feasible: npt.NDArray[np.bool_],
    ) -> IntArray:
        """Per row, the index of the candidate picked by ``objective="frontier"``: the farthest feasible one,
        or, within two nadir gaps below it, the farthest feasible one whose own nadir band holds no
        uncovered cell (a flown pass's far side covers it).

        Args:
            v_m, uncovered: (n,) per cell, rows order.
            ends: (r,) one past each row's last cell; i0: (r,) each row's frontier cell.
            cand: (r, k) candidate offsets; gap: (r,) the pass's nadir gap per row.
            feasible: (r, k) candidates that close the frontier.
        """
        n_cand = cand.shape[1]
        far = n_cand - 1 - np.argmax(feasible[:, ::-1], axis=1)  # (r,) the farthest feasible
        v_hi = cand[:, -1] + gap
        i2 = row_searchsorted(v_m, i0, ends, v_hi)
        width = int(max(int((i2 - i0).max()), 1))
        idx = i0[:, None] + np.arange(width)[None, :]
        valid = idx < i2[:, None]
        idx = np.minimum(idx, v_m.size - 1)
        still = valid & uncovered[idx]  # (r, m)
        band_open = np.empty(cand.shape, dtype=bool)  # (r, k): a cell still uncovered in the pass's nadir band
        nadir_open(np.ascontiguousarray(cand), v_m[idx], still, gap, band_open)
        v_far = cand[np.arange(cand.shape[0]), far]
        near = cand >= (v_far - 2.0 * gap)[:, None] - 1e-9
        ok = feasible & ~band_open & near
        closed = n_cand - 1 - np.argmax(ok[:, ::-1], axis=1)
        pick: IntArray = np.where(ok.any(axis=1), closed, far).astype(np.int64)
        return pick


def lipschitz_envelope(u_m: FloatArray, upper_m: FloatArray, rate: float) -> FloatArray:
    """The largest profile w with w(u_i) <= upper_i and |w(u_i) - w(u_j)| <= rate |u_i - u_j|.

    That is w_i = min_j (upper_j + rate |u_i - u_j|), computed in two sweeps (a 1-D distance transform).

    Args:
        u_m: (k,) ascending sample positions (m).
        upper_m: (k,) upper bounds; +inf where there is none.
        rate: largest slope (m per m).

    Returns:
        (k,) the envelope; +inf everywhere when no bound is finite.
    """
    w = np.array(upper_m, dtype=np.float64)  # a contiguous copy
    du = np.diff(np.asarray(u_m, dtype=np.float64)) * rate
    envelope_sweeps(w, du)
    return w


def nominal_track_offsets(
    rule: SpacingRule,
    v_cells_m: FloatArray,
    sigma_m: float,
    eta_m: float,
    *,
    min_advance_m: float | None = None,
) -> tuple[list[float], FloatArray]:
    """Track offsets of a fixed lawnmower: the spacing rule on a 1-D profile with a fixed sigma.

    Args:
        rule: the spacing rule.
        v_cells_m: (m,) cross-track offsets of the workspace's cells, ascending (all rows identical).
        sigma_m: cross-track sigma assumed for every pass.
        eta_m: path-tracking bound subtracted from each offset.
        min_advance_m: least advance of a track over the previous one (default one cell).

    With ``objective="frontier"`` (what ``planner.credit_ahead`` gives every planner) each pass is credited on
    both sides of its nadir and the passes come in pairs, except within one reach of the far edge, where only
    the side behind counts (the last pass is placed at or beyond the edge); otherwise behind only.

    Returns:
        The offsets, and the planned profile P(W >= w_th) after all passes, (m,).
    """
    adv = rule.cell_m if min_advance_m is None else min_advance_m
    p = np.zeros_like(v_cells_m, dtype=np.float64)
    tracks: list[float] = []
    starts = np.array([0, v_cells_m.size], dtype=np.int64)
    sig = np.array([sigma_m])
    # Within one reach of the far edge (the last cell's outer side) only the side behind a pass counts.
    far_edge = float(v_cells_m[-1]) + 0.5 * rule.cell_m if v_cells_m.size else 0.0
    inner = v_cells_m < far_edge - rule.reach_m
    while len(tracks) < MAX_LEGS:
        unc = p < rule.p2 - COVERED_TOL
        vstar = rule.offset(v_cells_m, p, unc, starts, sig)
        if vstar is None:
            break
        v = vstar - eta_m
        if tracks:
            v = max(v, tracks[-1] + adv)
        tracks.append(v)
        after = rule.apply(v_cells_m, p, v, sigma_m)
        if rule.objective == "frontier":
            both = 1.0 - (1.0 - p) * (1.0 - rule.credit(v_cells_m - v, sigma_m))
            after = np.where(inner, both, after)
        p = after
    return tracks, p

