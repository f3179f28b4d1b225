"""Completion legs: one leg over the cells a survey's own map still shows uncovered.

When the boustrophedon has reached the far boundary, or whenever the smoothed map shows cells behind the
frontier that no planned leg will reach (a strip along the near edge once the first leg has been smoothed
away from it, a nadir the next leg no longer closes), the adaptive planner flies completion legs until the
map is complete. :func:`completion_leg` places one of them.

The rule is the boustrophedon's (:mod:`vehicle_agent.spacing`): a cell of planning probability ``p`` needs
a pass credit ``need = 1 − (1 − P2)/(1 − p)`` to reach P2, and the Theorem 1 credit of a pass with
cross-track sigma σ at cross-track distance δ is ``2Φ(d/σ) − 1``, d the distance of |δ| from the border of
the level set {y : P(|y|) ≥ w_th}. So the pass reaches the cell when |δ| lies in ``[a + t, b − t]`` for a
level-set interval (a, b), ``t = σ Φ⁻¹((1 + need)/2)``; the path-tracking bound η narrows that band by η on
both sides (the leg may lie anywhere within η of its plan). Unlike a boustrophedon leg, whose far side is
left for the next leg, a completion leg is credited on both sides: there is no next leg to rely on.

Placement. Per row (a u-bin one cell wide) and per offset v on a grid of cell_m / 4, the number of
uncovered cells a pass at v brings to P2. The leg is a polyline with a vertex every ``knot_m`` whose offset
changes by at most ``rate`` per metre; the vertices are chosen by dynamic programming over that grid (each
vertex scores the rows nearest to it) to cover as many cells as possible. Among placements that cover the
same cells, the one with the most slack is taken: the score also counts each covered cell once per extra
``slack_step_m`` of band it still has on both sides (up to ``slack_levels``), so the leg sits in the middle
of what it must cover rather than at an edge of it, and the smoothing that follows the next surfacing (which
moves the flown leg by about its dead-reckoned sigma) is less likely to take cells back out of its swath.
Last, a tiny cost per change of offset keeps the leg straight where nothing is left to cover.

Grouping. Cells that one leg can reach together (a near-edge strip and a nadir gap 20 m from it) are
covered by one leg; what it cannot reach is left for the next completion leg, planned from the map after
the next surfacing.

No I/O; pure functions of their arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

from vehicle_agent.spacing import SpacingRule

__all__ = ["CompletionPlan", "completion_leg", "pass_reaches"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_SLACK_STEP_M: Final = 0.5
_SLACK_LEVELS: Final = 8  # slack counted up to 4 m beyond what a cell needs
_STRAIGHT_COST: Final = 1e-3  # per grid step of offset change between vertices (a tie-break only)


@dataclass(frozen=True)
class CompletionPlan:
    """A completion leg as planned.

    Attributes:
        knots_u_m, knots_v_m: (k,) the polyline's vertices in the track frame, u ascending.
        v_rows_m: (n_rows,) the leg's offset at each row (interpolated between vertices).
        covers: (n,) cells (rows order) the leg is planned to bring to P2.
    """

    knots_u_m: FloatArray
    knots_v_m: FloatArray
    v_rows_m: FloatArray
    covers: BoolArray

    @property
    def n_covered(self) -> int:
        return int(np.count_nonzero(self.covers))


def _need(p: FloatArray, p2: float) -> FloatArray:
    """The pass credit that brings cells of probability ``p`` (all below P2) to P2 by MAX combination."""
    out: FloatArray = 1.0 - (1.0 - p2) / (1.0 - np.minimum(p, p2 - 1e-12))
    return out


def _bands(rule: SpacingRule, t_m: FloatArray, shrink_m: float) -> list[tuple[FloatArray, FloatArray]]:
    """Signed cross-track bands [lo, hi] (each (m,)) in which a pass reaches cells needing margin ``t_m``.

    ``shrink_m`` narrows each band on both sides (η, plus any slack asked for); empty bands have lo > hi.
    """
    out: list[tuple[FloatArray, FloatArray]] = []
    for a, b in rule.intervals:
        if b <= 0.0:
            continue  # the mirror image of a positive interval: |δ| covers it
        hi = b - t_m
        if a < 0.0:  # an interval around the nadir: one band through zero
            out.append((-hi + shrink_m, hi - shrink_m))
            continue
        lo = a + t_m
        ok = lo <= hi
        out.append((np.where(ok, lo + shrink_m, np.inf), np.where(ok, hi - shrink_m, -np.inf)))
        out.append((np.where(ok, -hi + shrink_m, np.inf), np.where(ok, -lo - shrink_m, -np.inf)))
    return out


def pass_reaches(
    rule: SpacingRule, delta_m: FloatArray, sigma_m: FloatArray, need: FloatArray, eta_m: float
) -> BoolArray:
    """Whether a pass at signed cross-track offset ``delta_m`` (cell minus track) brings each cell to P2.

    Args:
        rule: the spacing rule (its credit kind and level set).
        delta_m, sigma_m, need: (m,) per cell: offset from the pass, the pass's sigma there, the credit needed.
        eta_m: the path-tracking bound; the pass must reach the cell from anywhere within it.
    """
    d = np.asarray(delta_m, dtype=np.float64)
    if rule.credit_kind != "theorem1":
        ok = np.ones(d.shape, dtype=bool)
        for s in (-eta_m, 0.0, eta_m):
            for sig in np.unique(sigma_m):
                sel = sigma_m == sig
                ok[sel] &= rule.credit(d[sel] + s, float(sig)) >= need[sel] - 1e-9
        return ok
    t = np.asarray(sigma_m, dtype=np.float64) * ndtri(0.5 * (1.0 + np.clip(need, 0.0, 1.0 - 1e-12)))
    reach = np.zeros(d.shape, dtype=bool)
    for lo, hi in _bands(rule, t, eta_m):
        reach |= (d >= lo - 1e-9) & (d <= hi + 1e-9)
    return reach


def _row_counts(
    rule: SpacingRule,
    v_cells: FloatArray,
    row_cells: IntArray,
    sigma_cells: FloatArray,
    need: FloatArray,
    grid0_m: float,
    n_grid: int,
    n_rows: int,
    eta_m: float,
    shrink_m: float,
) -> FloatArray:
    """(n_rows, n_grid) per row and grid offset, the number of the given cells a pass there reaches."""
    diff = np.zeros((n_rows, n_grid + 1))
    step = rule.step_m
    if rule.credit_kind == "theorem1":
        t = sigma_cells * ndtri(0.5 * (1.0 + np.clip(need, 0.0, 1.0 - 1e-12)))
        for lo, hi in _bands(rule, t, eta_m + shrink_m):
            # A pass at v reaches cell c when v_c − v lies in [lo, hi]: v in [v_c − hi, v_c − lo].
            ok = lo <= hi
            i0 = np.ceil((v_cells - hi - grid0_m) / step - 1e-9)
            i1 = np.floor((v_cells - lo - grid0_m) / step + 1e-9)
            ok &= (i1 >= 0) & (i0 <= n_grid - 1)
            i0 = np.clip(i0[ok], 0, n_grid - 1).astype(np.int64)
            i1 = np.clip(i1[ok], 0, n_grid - 1).astype(np.int64)
            r = row_cells[ok]
            np.add.at(diff, (r, i0), 1.0)
            np.add.at(diff, (r, i1 + 1), -1.0)
        out: FloatArray = np.cumsum(diff, axis=1)[:, :n_grid]
        return out
    grid = grid0_m + np.arange(n_grid) * step
    counts = np.zeros((n_rows, n_grid))
    for i in range(v_cells.size):
        delta = v_cells[i] - grid
        ok = pass_reaches(
            rule, delta, np.full(n_grid, sigma_cells[i]), np.full(n_grid, need[i]), eta_m + shrink_m
        )
        counts[row_cells[i]] += ok
    return counts


def completion_leg(
    rule: SpacingRule,
    v_m: FloatArray,
    p: FloatArray,
    uncovered: BoolArray,
    row_of: IntArray,
    u_rows_m: FloatArray,
    sigma_rows_m: FloatArray,
    *,
    eta_m: float,
    rate: float,
    knot_m: float,
) -> CompletionPlan | None:
    """The completion leg that brings the most uncovered cells to P2 (see the module docstring).

    Args:
        rule: the spacing rule.
        v_m, p, uncovered, row_of: (n,) per cell: cross-track offset, P(W >= w_th), whether it is still to
            be covered, its row.
        u_rows_m: (n_rows,) ascending along-track centre of each row.
        sigma_rows_m: (n_rows,) the cross-track sigma predicted for the leg at each row.
        eta_m: path-tracking bound.
        rate: largest change of the leg's offset per metre along it.
        knot_m: along-track spacing of the polyline's vertices.

    Returns:
        The plan, or None when no leg reaches any uncovered cell.
    """
    idx = np.flatnonzero(uncovered)
    if idx.size == 0:
        return None
    n_rows = u_rows_m.size
    step = rule.step_m
    v_c, r_c = v_m[idx], row_of[idx]
    s_c = sigma_rows_m[r_c]
    need = _need(p[idx], rule.p2)
    grid0 = math.floor((float(v_c.min()) - rule.reach_m) / step) * step
    n_grid = math.ceil((float(v_c.max()) + rule.reach_m - grid0) / step) + 1
    counts = _row_counts(rule, v_c, r_c, s_c, need, grid0, n_grid, n_rows, eta_m, 0.0)
    if not np.any(counts > 0.0):
        return None
    slack = np.zeros_like(counts)
    for k in range(1, _SLACK_LEVELS + 1):
        slack += _row_counts(rule, v_c, r_c, s_c, need, grid0, n_grid, n_rows, eta_m, k * _SLACK_STEP_M)
    weight = _SLACK_LEVELS * idx.size + 1.0  # covering one more cell outweighs any slack
    score_rows = weight * counts + slack

    # Vertices every knot_m over the rows; each scores the rows nearest to it.
    u0, u1 = float(u_rows_m[0]), float(u_rows_m[-1])
    n_knots = max(2, math.ceil((u1 - u0) / knot_m - 1e-9) + 1)
    ku = np.linspace(u0, u1, n_knots)
    nearest = np.clip(np.rint((u_rows_m - u0) / max(ku[1] - ku[0], 1e-9)).astype(np.int64), 0, n_knots - 1)
    score = np.zeros((n_knots, n_grid))
    np.add.at(score, nearest, score_rows)
    max_step = max(0, math.floor(rate * (ku[1] - ku[0]) / step + 1e-9))
    best = score[0].copy()
    back = np.zeros((n_knots, n_grid), dtype=np.int64)
    for j in range(1, n_knots):
        cand = np.full((2 * max_step + 1, n_grid), -np.inf)
        for s in range(-max_step, max_step + 1):
            # Arriving at grid index i from i - s.
            lo, hi = max(0, s), n_grid + min(0, s)
            cand[s + max_step, lo:hi] = best[lo - s : hi - s] - _STRAIGHT_COST * abs(s)
        pick = np.argmax(cand, axis=0)
        back[j] = np.arange(n_grid) - (pick - max_step)
        best = cand[pick, np.arange(n_grid)] + score[j]
    path = np.empty(n_knots, dtype=np.int64)
    path[-1] = int(np.argmax(best))
    for j in range(n_knots - 1, 0, -1):
        path[j - 1] = back[j, path[j]]
    kv = grid0 + path * step
    v_rows: FloatArray = np.interp(u_rows_m, ku, kv)
    covers = np.zeros(v_m.size, dtype=bool)
    covers[idx] = pass_reaches(rule, v_c - v_rows[r_c], s_c, need, eta_m)
    if not np.any(covers):
        return None
    return CompletionPlan(ku.astype(np.float64), kv.astype(np.float64), v_rows, covers)
