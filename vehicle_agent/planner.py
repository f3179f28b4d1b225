"""Boustrophedon survey planning over a convex workspace: two fixed lawnmowers and the adaptive planner.

Track frame. ``a`` is the unit vector along the track heading (``PlannerConfig.track_heading_deg``, a compass
heading), ``n`` the unit normal; a point p (east, north) has along-track ``u = a·p`` and cross-track
``v = n·p`` (m). ``n``'s sign is chosen so that the sweep advances in +v from the polygon side nearest the
vehicle start. A track at offset v spans the polygon's extent in u over the strip between the previous
track and this one (for a polygon narrowing along the sweep the cells behind a track reach further in u
than its own chord), extended by ``turn_margin_m`` at both ends so that the vehicle turns outside the
workspace; legs alternate direction and the first starts at the end nearer the vehicle.

Spacing rule (:class:`SpacingRule`). The frontier of a row (a strip of cells one cell wide across track)
is its smallest uncovered v. A pass at offset v with cross-track sigma σ credits each cell P̆(|v_c − v|, σ),
combined by MAX, ``P_new = 1 − (1 − P_old)(1 − P̆)``. v*(row) is the largest v, on a grid of cell_m/4,
such that every uncovered cell between the frontier and the pass's own nadir gap reaches P2; the track
offset is min over rows of v*(row) − η (paper eq. 47). Each pass leaves its nadir for the next one: what
a pass sees ahead of itself is not credited for planning (the next pass must cover everything from this
pass's nadir to its own anyway). With the field curve, η = 1 m and σ = 0 the tracks are 20.0 m apart
(the band [1.32, 22.33] m less the nadir and η), and the last one may lie beyond the far edge.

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

The adaptive planner for the same reason does not take the map's Lemma 1 values at face value: a cell
within sonar range of a flown leg counts with the smaller of the map's value and the planning credit of
the legs flown (at the offsets and sigmas the planner predicted for them). The map still lowers it where
the estimated track left real holes; cells no leg has come near keep the map's value. Cells left
uncovered more than a nadir gap and a cell behind the previous track are not revisited: the sweep only
moves forward, by at least one cell per leg, which bounds the number of legs.

Covariance prediction (:func:`propagate_pose_cov`) is the Pose2 odometry model in the local frame,
Σ ← A Σ Aᵀ + Q per keyframe, A = [[1, 0, −Δn], [0, 1, Δe], [0, 0, 1]],
Q = diag((σ_dvl dt)², (σ_dvl dt)², q dt) with q the heading random-walk intensity (rad²/s).

Not thread-safe; owned by the vehicle's mission thread. No I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal, Protocol

import numpy as np
import numpy.typing as npt
from scipy.special import ndtr, ndtri

from fleet.config import (
    CoverageConfig,
    EstimatorConfig,
    NoiseConfig,
    PlannerConfig,
    PlannerKind,
    VehicleConfig,
)
from vehicle_agent.beliefs import PoseBelief, yaw_from_heading
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.workspace import Workspace

__all__ = [
    "AdaptivePlanner",
    "CoverageView",
    "CreditKind",
    "LawnmowerPlanner",
    "Leg",
    "SpacingRule",
    "SurveyPlanner",
    "TrackFrame",
    "make_planner",
    "nominal_track_offsets",
    "propagate_pose_cov",
    "surfaces_before_leg",
    "world_pose_cov",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
CreditKind = Literal["theorem1", "lemma1"]

FEEDBACK_RATE_M_PER_M: Final = 0.1
"""The real-time feedback moves a track by at most this much offset per metre travelled along it."""
_COVERED_TOL: Final = 1e-5  # the map stores P as uint16; CoverageMap.covered_grid allows half a step
_MAX_LEGS: Final = 10000
_SIGMA_ZERO_M: Final = 1e-9  # below this a pass is planned as exact


# ---------------------------------------------------------------------------------------------- values


@dataclass(frozen=True, slots=True)
class Leg:
    """One straight survey leg in the local frame (x east, y north, metres).

    Attributes:
        index: 0 for the first leg of the survey.
        v_m: cross-track offset of the track in the planner's track frame.
        direction: +1 when the leg runs along +u (the track heading), -1 against it.
        start_east_m, start_north_m, end_east_m, end_north_m: the ends, outside the workspace by the
            turn margin.
        projected: True for legs of :meth:`SurveyPlanner.planned_tracks` not yet planned for real.
    """

    index: int
    v_m: float
    direction: int
    start_east_m: float
    start_north_m: float
    end_east_m: float
    end_north_m: float
    projected: bool = False

    @property
    def yaw_rad(self) -> float:
        """Direction of travel, counter-clockwise from east."""
        return math.atan2(self.end_north_m - self.start_north_m, self.end_east_m - self.start_east_m)

    @property
    def length_m(self) -> float:
        return math.hypot(self.end_east_m - self.start_east_m, self.end_north_m - self.start_north_m)


class CoverageView(Protocol):
    """What the planner reads of a coverage map (:class:`~vehicle_agent.coverage_map.CoverageMap` has it)."""

    @property
    def prob_covered_grid(self) -> npt.NDArray[np.float32]:
        """(nx, ny) P(W >= w_th) over the workspace's cell box."""
        ...


class SurveyPlanner(Protocol):
    """The interface every planner offers to the guidance and the mission runner."""

    @property
    def kind(self) -> PlannerKind: ...

    @property
    def frame(self) -> TrackFrame: ...

    @property
    def spacing_m(self) -> float:
        """Offset of the current (last planned) leg from the previous one (the first: from the workspace edge)."""
        ...

    @property
    def done(self) -> bool: ...

    def current_leg(self) -> Leg | None: ...

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        """Plan the next leg from the estimate at the end of the current one; None when the survey is done."""
        ...

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        """Real-time feedback while on a leg; returns the (possibly moved) current leg."""
        ...

    def planned_tracks(self) -> list[Leg]: ...


def surfaces_before_leg(leg_index: int, surface_every_tracks: int) -> bool:
    """True when the vehicle surfaces for GPS before leg ``leg_index`` (after every N-th leg; 0 = never)."""
    return surface_every_tracks > 0 and leg_index > 0 and leg_index % surface_every_tracks == 0


# ---------------------------------------------------------------------------------------------- geometry


class TrackFrame:
    """The (u along-track, v cross-track) frame of a boustrophedon survey over a convex polygon.

    Args:
        polygon: vertices (east, north) in metres, either orientation.
        track_heading_deg: compass heading of the tracks (clockwise from north; 0 = tracks run N-S).
        start_east_m, start_north_m: where the vehicle starts; the sweep begins at the nearer side.
    """

    def __init__(
        self,
        polygon: Sequence[tuple[float, float]],
        track_heading_deg: float,
        start_east_m: float,
        start_north_m: float,
    ) -> None:
        yaw = yaw_from_heading(math.radians(track_heading_deg))  # compass heading -> yaw from east
        self.along: tuple[float, float] = (math.cos(yaw), math.sin(yaw))
        nrm = (math.sin(yaw), -math.cos(yaw))  # to the right of the along-track axis
        pts = np.asarray(polygon, dtype=np.float64)
        v = pts @ np.array(nrm)
        v_start = nrm[0] * start_east_m + nrm[1] * start_north_m
        if abs(v_start - v.max()) < abs(v_start - v.min()):
            nrm = (-nrm[0], -nrm[1])
        self.normal: tuple[float, float] = nrm
        self.polygon_uv: FloatArray = np.stack(self.to_uv(pts[:, 0], pts[:, 1]), axis=1)
        self.u_min = float(self.polygon_uv[:, 0].min())
        self.u_max = float(self.polygon_uv[:, 0].max())
        self.v_min = float(self.polygon_uv[:, 1].min())
        self.v_max = float(self.polygon_uv[:, 1].max())
        u_start, _ = self.to_uv(start_east_m, start_north_m)
        # The first leg starts at the u-end nearer the vehicle.
        self.first_direction = (
            1 if abs(float(u_start) - self.u_min) <= abs(float(u_start) - self.u_max) else -1
        )

    def to_uv(self, east_m: npt.ArrayLike, north_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Local (east, north) to track-frame (u, v), metres."""
        e = np.asarray(east_m, dtype=np.float64)
        n = np.asarray(north_m, dtype=np.float64)
        a, nr = self.along, self.normal
        return a[0] * e + a[1] * n, nr[0] * e + nr[1] * n

    def to_en(self, u_m: float, v_m: float) -> tuple[float, float]:
        """Track-frame (u, v) to local (east, north), metres."""
        a, nr = self.along, self.normal
        return u_m * a[0] + v_m * nr[0], u_m * a[1] + v_m * nr[1]

    def chord(self, v_m: float) -> tuple[float, float] | None:
        """The polygon's (u_lo, u_hi) at cross-track offset ``v_m``; None outside the polygon."""
        p = self.polygon_uv
        us: list[float] = []
        for i in range(len(p)):
            (u0, v0), (u1, v1) = p[i], p[(i + 1) % len(p)]
            if abs(v0 - v_m) <= 1e-9:
                us.append(float(u0))
            if (v0 - v_m) * (v1 - v_m) < 0.0:
                t = (v_m - v0) / (v1 - v0)
                us.append(float(u0 + t * (u1 - u0)))
        return (min(us), max(us)) if us else None

    def u_extent(self, v0_m: float, v1_m: float) -> tuple[float, float]:
        """The polygon's extent in u over the strip of offsets between ``v0_m`` and ``v1_m``.

        The strip is clamped to the polygon's extent in v, so a track beyond the far edge gets the chord at
        that edge. For a convex polygon the extremes lie on the strip's borders or at vertices inside it.
        """
        lo = min(max(min(v0_m, v1_m), self.v_min), self.v_max)
        hi = max(min(max(v0_m, v1_m), self.v_max), self.v_min)
        us: list[float] = []
        for v in (lo, hi):
            c = self.chord(v)
            if c is not None:
                us.extend(c)
        p = self.polygon_uv
        inside = (p[:, 1] >= lo - 1e-9) & (p[:, 1] <= hi + 1e-9)
        us.extend(p[inside, 0].tolist())
        return min(us), max(us)

    def make_leg(
        self, index: int, v_m: float, direction: int, u_lo: float, u_hi: float, *, projected: bool = False
    ) -> Leg:
        """A leg at offset ``v_m`` from ``u_lo`` to ``u_hi`` (already including the turn margins)."""
        u0, u1 = (u_lo, u_hi) if direction > 0 else (u_hi, u_lo)
        e0, n0 = self.to_en(u0, v_m)
        e1, n1 = self.to_en(u1, v_m)
        return Leg(index, float(v_m), int(direction), e0, n0, e1, n1, projected)

    def leg_u(self, leg: Leg) -> tuple[float, float]:
        """(u_start, u_end) of a leg."""
        us, _ = self.to_uv(leg.start_east_m, leg.start_north_m)
        ue, _ = self.to_uv(leg.end_east_m, leg.end_north_m)
        return float(us), float(ue)


# ---------------------------------------------------------------------------------------------- spacing


class SpacingRule:
    """The track-spacing rule shared by all planners (see the module docstring).

    Args:
        model: the single-reading model (sensor curve and confidence levels; w_th is its threshold level).
        p2: the per-cell coverage probability P2.
        cell_m: cell size; the offset search grid is cell_m / 4.
        credit: ``"theorem1"`` (default, the robust Theorem 1 bound) or ``"lemma1"`` (Lemma 1 itself).
    """

    def __init__(
        self, model: SingleReadingModel, *, p2: float, cell_m: float, credit: CreditKind = "theorem1"
    ) -> None:
        self.model = model
        self.p2 = p2
        self.cell_m = cell_m
        self.step_m = cell_m / 4.0
        self.credit_kind: CreditKind = credit
        w_th = float(model.levels.w[model.levels.th_index])
        self.intervals: list[tuple[float, float]] = model.curve.symmetric_intervals(w_th)
        ends = [b for _, b in self.intervals if math.isfinite(b)]
        self.reach_m = max(ends) if ends else model.max_range_m  # beyond it a pass credits nothing
        self.alpha = float(ndtri(0.5 * (1.0 + p2)))  # Theorem 1: Φ_N(α) = P2 in one dimension
        self._gap_cache: dict[float, float] = {}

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

    def nadir_gap_m(self, sigma_m: float) -> float:
        """Half-width of the band around a pass's nadir it leaves below P2 on its own (m).

        If no range reaches P2 in one pass (very large sigma), the range of the largest credit instead, so
        that a pass still puts the frontier where it helps most.
        """
        key = round(max(sigma_m, 0.0), 4)
        hit = self._gap_cache.get(key)
        if hit is not None:
            return hit
        if self.credit_kind == "theorem1":
            s = self.alpha * key
            best = math.inf
            for a, b in self.intervals:
                lo, hi = max(a + s, 0.0), b - s
                if lo <= hi + 1e-12:
                    best = min(best, lo)
            if not math.isfinite(best):
                widest = max(self.intervals, key=lambda ab: ab[1] - max(ab[0], 0.0))
                best = max(0.5 * (widest[0] + widest[1]), 0.0)
        else:
            y = np.arange(0.0, self.reach_m + 1.0, 1.0 / 64.0)
            c = self.credit(y, key)
            ok = np.flatnonzero(c >= self.p2 - 1e-9)
            best = float(y[ok[0]]) if ok.size else float(y[int(np.argmax(c))])
        self._gap_cache[key] = best
        return best

    def behind_credit(self, delta_m: npt.ArrayLike, sigma_m: float) -> FloatArray:
        """The credit a flown pass keeps for planning: only on its side toward the frontier.

        Args:
            delta_m: signed cross-track offsets of cells from the track, v_c − v (m, any shape).
            sigma_m: the pass's cross-track sigma.
        """
        d = np.asarray(delta_m, dtype=np.float64)
        out: FloatArray = np.where(d < 0.0, self.credit(d, sigma_m), 0.0)
        return out

    def apply(self, v_cells_m: FloatArray, p: FloatArray, v_track_m: float, sigma_m: float) -> FloatArray:
        """Planning P(W >= w_th) of cells after a pass at ``v_track_m`` (MAX combination, behind only)."""
        g = self.behind_credit(v_cells_m - v_track_m, sigma_m)
        out: FloatArray = 1.0 - (1.0 - p) * (1.0 - g)
        return out

    # -------------------------------------------------------------------------------- offsets

    def row_offset(
        self, v_m: FloatArray, p: FloatArray, uncovered: npt.NDArray[np.bool_], sigma_m: float
    ) -> float:
        """v*(row): the largest offset on the search grid whose pass closes this row's frontier.

        Args:
            v_m: (m,) cross-track offsets of the row's cells, ascending.
            p: (m,) their P(W >= w_th) as the planner sees it.
            uncovered: (m,) bool, True for the cells the pass may have to cover; at least one.
            sigma_m: cross-track sigma of the pass at this row.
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
        need = 1.0 - (1.0 - self.p2) / (1.0 - np.minimum(p[sel], self.p2 - 1e-12))
        delta = cand[:, None] - vc[None, :]
        required = delta >= gap - 1e-9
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
    ) -> float | None:
        """min over rows of v*(row), or None when no row has an uncovered cell.

        Args:
            v_m, p, uncovered: (n,) per cell, grouped by row and ascending in v within a row.
            row_start: (n_rows + 1,) index of each row's first cell, then n.
            sigma_rows_m: (n_rows,) cross-track sigma of the pass at each row.
            row_mask: (n_rows,) rows to consider (default all).
        """
        if v_m.size == 0:
            return None
        first = np.minimum.reduceat(np.where(uncovered, v_m, np.inf), row_start[:-1])
        active = np.isfinite(first)
        if row_mask is not None:
            active &= row_mask
        rows = np.flatnonzero(active)
        if rows.size == 0:
            return None
        if self.credit_kind == "theorem1":
            return float(self._row_offsets(v_m, p, uncovered, row_start, sigma_rows_m, rows).min())
        best = math.inf
        for r in rows.tolist():
            a, b = int(row_start[r]), int(row_start[r + 1])
            best = min(best, self.row_offset(v_m[a:b], p[a:b], uncovered[a:b], float(sigma_rows_m[r])))
        return best

    def _row_offsets(
        self,
        v_m: FloatArray,
        p: FloatArray,
        uncovered: npt.NDArray[np.bool_],
        row_start: IntArray,
        sigma_rows_m: FloatArray,
        rows: IntArray,
    ) -> FloatArray:
        """:meth:`row_offset` of many rows at once (Theorem 1 credit): (r,) v* of ``rows``."""
        starts, ends = row_start[rows], row_start[rows + 1]
        # Index of each row's first uncovered cell.
        unc_idx = np.flatnonzero(uncovered)
        i0 = unc_idx[np.searchsorted(unc_idx, starts)]
        f = v_m[i0]
        sig = sigma_rows_m[rows].astype(np.float64)
        gap = np.array([self.nadir_gap_m(float(x)) for x in sig])
        k0 = np.floor(f / self.step_m + 1e-9)
        n_cand = math.ceil(self.reach_m / self.step_m) + 2
        cand = (k0[:, None] + np.arange(n_cand + 1)[None, :]) * self.step_m  # (r, k)
        v_top = cand[:, -1] - gap + 1e-9
        # The cells each row's pass can be required to cover: from the frontier to v_top.
        i1 = np.array(
            [
                np.searchsorted(v_m[a:b], t, side="right") + a
                for a, b, t in zip(starts, ends, v_top, strict=True)
            ]
        )
        width = int(max(int((i1 - i0).max()), 1))
        idx = i0[:, None] + np.arange(width)[None, :]
        valid = idx < i1[:, None]
        idx = np.minimum(idx, v_m.size - 1)
        vc = v_m[idx]
        sel = valid & uncovered[idx]
        need = 1.0 - (1.0 - self.p2) / (1.0 - np.minimum(p[idx], self.p2 - 1e-12))
        t = sig[:, None] * ndtri(0.5 * (1.0 + np.clip(need, 0.0, 1.0 - 1e-12)))  # (r, m)
        delta = cand[:, :, None] - vc[:, None, :]  # (r, k, m)
        required = (delta >= gap[:, None, None] - 1e-9) & sel[:, None, :]
        reach = np.zeros(delta.shape, dtype=bool)
        for a, b in self.intervals:
            reach |= (delta >= a + t[:, None, :] - 1e-9) & (delta <= b - t[:, None, :] + 1e-9)
        feasible = ~np.any(required & ~reach, axis=2)  # (r, k)
        any_ok = feasible.any(axis=1)
        last = n_cand - np.argmax(feasible[:, ::-1], axis=1)
        out: FloatArray = np.where(any_ok, cand[np.arange(rows.size), last], f)
        return out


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

    Returns:
        The offsets, and the planned profile P(W >= w_th) after all passes, (m,).
    """
    adv = rule.cell_m if min_advance_m is None else min_advance_m
    p = np.zeros_like(v_cells_m, dtype=np.float64)
    tracks: list[float] = []
    starts = np.array([0, v_cells_m.size], dtype=np.int64)
    sig = np.array([sigma_m])
    while len(tracks) < _MAX_LEGS:
        unc = p < rule.p2 - _COVERED_TOL
        vstar = rule.offset(v_cells_m, p, unc, starts, sig)
        if vstar is None:
            break
        v = vstar - eta_m
        if tracks:
            v = max(v, tracks[-1] + adv)
        tracks.append(v)
        p = rule.apply(v_cells_m, p, v, sigma_m)
    return tracks, p


# ---------------------------------------------------------------------------------------------- covariance


def world_pose_cov(
    belief: PoseBelief, pose_cov: FloatArray | None, default_heading_sigma_rad: float
) -> FloatArray:
    """(3, 3) pose covariance over (east, north, yaw) in the local frame.

    Args:
        belief: the pose estimate (its ``cov_en_m2`` is used when ``pose_cov`` is None).
        pose_cov: (3, 3) Pose2 covariance in GTSAM's body tangent order (x, y, theta), as
            ``TrajectorySmoother.cov_pose`` returns it; or None.
        default_heading_sigma_rad: heading sigma assumed without ``pose_cov`` (no cross-correlation).
    """
    if pose_cov is None:
        out = np.zeros((3, 3))
        out[:2, :2] = belief.cov_en_m2
        out[2, 2] = default_heading_sigma_rad**2
        return out
    c, s = math.cos(belief.yaw_rad), math.sin(belief.yaw_rad)
    # Body tangent to local frame: the position part rotates by R(yaw), theta is unchanged.
    g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = g @ np.asarray(pose_cov, dtype=np.float64) @ g.T
    return 0.5 * (out + out.T)


def propagate_pose_cov(
    cov_w: FloatArray,
    d_east_m: float,
    d_north_m: float,
    dt_s: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> FloatArray:
    """One odometry step of the (east, north, yaw) covariance: Σ ← A Σ Aᵀ + Q.

    Args:
        cov_w: (3, 3) covariance in the local frame.
        d_east_m, d_north_m: the step's displacement.
        dt_s: the step's duration; Q is that of the keyframe model, scaled to ``dt_s``.
        noise: DVL and heading random-walk noise.
        keyframe_s: the estimator's keyframe interval (the DVL noise is per keyframe).
    """
    a = np.array([[1.0, 0.0, -d_north_m], [0.0, 1.0, d_east_m], [0.0, 0.0, 1.0]])
    q_pos = noise.dvl_sigma_mps**2 * keyframe_s * dt_s  # = (σ_dvl dt)² when dt = keyframe_s
    q_yaw = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2 * dt_s
    out = a @ cov_w @ a.T
    out[0, 0] += q_pos
    out[1, 1] += q_pos
    out[2, 2] += q_yaw
    return out


def _cross_track_profile(
    cov_w: FloatArray,
    yaw_rad: float,
    length_m: float,
    speed_mps: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> tuple[FloatArray, FloatArray]:
    """Predicted cross-track sigma along a straight line: (s_m, sigma_m), both (k,), s from 0 to length."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    # Only the cross-track row of the covariance matters: y_c = n·p with n = (-sin, cos); in a frame aligned
    # with the line, one step adds d to the cross-track error per radian of heading error.
    n_vec = np.array([-s, c])
    p_cc = float(n_vec @ cov_w[:2, :2] @ n_vec)
    p_ct = float(n_vec @ cov_w[:2, 2])
    p_tt = float(cov_w[2, 2])
    step = speed_mps * keyframe_s
    k = max(1, math.ceil(length_m / step))
    q_pos = (noise.dvl_sigma_mps * keyframe_s) ** 2
    q_yaw = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2 * keyframe_s
    ss = np.empty(k + 1)
    sig = np.empty(k + 1)
    ss[0], sig[0] = 0.0, math.sqrt(max(p_cc, 0.0))
    for i in range(1, k + 1):
        p_cc += 2.0 * step * p_ct + step * step * p_tt + q_pos
        p_ct += step * p_tt
        p_tt += q_yaw
        ss[i] = i * step
        sig[i] = math.sqrt(max(p_cc, 0.0))
    return ss, sig


# ---------------------------------------------------------------------------------------------- lawnmowers


def _nominal_cells(frame: TrackFrame, cell_m: float) -> FloatArray:
    m = max(1, math.ceil((frame.v_max - frame.v_min) / cell_m - 1e-9))
    out: FloatArray = frame.v_min + (np.arange(m, dtype=np.float64) + 0.5) * cell_m
    return out


class LawnmowerPlanner:
    """A pre-planned lawnmower: ``zero-error`` (sigma 0) or ``worst-case`` (``worst_case_sigma_m``).

    The tracks are computed once, from the spacing rule on a nominal 1-D profile; the estimate and the
    map are ignored.
    """

    def __init__(
        self,
        kind: Literal["zero-error", "worst-case"],
        *,
        model: SingleReadingModel,
        planner_cfg: PlannerConfig,
        vehicle_cfg: VehicleConfig,
        coverage_cfg: CoverageConfig,
        credit: CreditKind = "theorem1",
    ) -> None:
        self._kind: PlannerKind = kind
        self._frame = TrackFrame(
            vehicle_cfg.polygon,
            planner_cfg.track_heading_deg,
            vehicle_cfg.start_east_m,
            vehicle_cfg.start_north_m,
        )
        self.rule = SpacingRule(model, p2=coverage_cfg.p2, cell_m=coverage_cfg.cell_m, credit=credit)
        self.sigma_m = 0.0 if kind == "zero-error" else planner_cfg.worst_case_sigma_m
        v_cells = _nominal_cells(self._frame, coverage_cfg.cell_m)
        offsets, self.profile = nominal_track_offsets(self.rule, v_cells, self.sigma_m, planner_cfg.eta_m)
        self.profile_v_m = v_cells
        self.track_offsets_m: tuple[float, ...] = tuple(offsets)
        margin = planner_cfg.turn_margin_m
        legs: list[Leg] = []
        prev = self._frame.v_min
        for i, v in enumerate(offsets):
            u_lo, u_hi = self._frame.u_extent(prev, v)
            direction = self._frame.first_direction * (1 if i % 2 == 0 else -1)
            legs.append(self._frame.make_leg(i, v, direction, u_lo - margin, u_hi + margin))
            prev = v
        self._legs = legs
        self._next = 0
        self._done = False

    @property
    def kind(self) -> PlannerKind:
        return self._kind

    @property
    def frame(self) -> TrackFrame:
        return self._frame

    @property
    def spacing_m(self) -> float:
        i = max(self._next - 1, 0)
        if not self._legs:
            return math.nan
        prev = self._legs[i - 1].v_m if i > 0 else self._frame.v_min
        return self._legs[i].v_m - prev

    @property
    def done(self) -> bool:
        return self._done

    def current_leg(self) -> Leg | None:
        if self._next == 0 or self._done:
            return None
        return self._legs[self._next - 1]

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        del belief, coverage_map, pose_cov  # a fixed plan
        if self._next >= len(self._legs):
            self._done = True
            return None
        self._next += 1
        return self._legs[self._next - 1]

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        del belief, coverage_map, pose_cov
        return self.current_leg()

    def planned_tracks(self) -> list[Leg]:
        return list(self._legs)


# ---------------------------------------------------------------------------------------------- adaptive


@dataclass(frozen=True)
class _Rows:
    """The workspace's cells grouped in rows across track (u-bins one cell wide), ascending v in each."""

    flat: IntArray  # (n,) index into the raveled (nx, ny) grid
    v_m: FloatArray  # (n,)
    row: IntArray  # (n,)
    start: IntArray  # (n_rows + 1,)
    u_m: FloatArray  # (n_rows,) along-track centre of each row

    @classmethod
    def build(cls, workspace: Workspace, frame: TrackFrame) -> _Rows:
        c = workspace.cell_m
        ix, iy = np.nonzero(workspace.mask)
        e = (workspace.ix0 + ix + 0.5) * c
        n = (workspace.iy0 + iy + 0.5) * c
        u, v = frame.to_uv(e, n)
        u_lo = float(u.min()) - 0.5 * c
        row = np.floor((u - u_lo) / c + 1e-9).astype(np.int64)
        order = np.lexsort((v, row))
        flat = np.ravel_multi_index((ix[order], iy[order]), workspace.shape).astype(np.int64)
        row = row[order]
        # Renumber to dense rows (a u-bin may be empty for a rotated grid).
        uniq, dense = np.unique(row, return_inverse=True)
        start = np.searchsorted(dense, np.arange(uniq.size + 1)).astype(np.int64)
        u_rows = u_lo + (uniq + 0.5) * c
        return cls(flat, v[order], dense.astype(np.int64), start, u_rows.astype(np.float64))

    @property
    def n_rows(self) -> int:
        return int(self.u_m.size)


class AdaptivePlanner:
    """The adaptive boustrophedon planner (paper, section 5): spacing from the map and predicted sigma.

    Before each leg the spacing rule runs on the map with the cross-track sigma predicted along that leg;
    while on it, :meth:`update` moves the track toward the offset recomputed for the rows still ahead, at
    most :data:`FEEDBACK_RATE_M_PER_M` of offset per metre travelled.

    Args:
        workspace: the map's workspace (cell grid and mask).
        model: the single-reading model.
        planner_cfg, vehicle_cfg, coverage_cfg, noise_cfg, estimator_cfg: the mission's config sections.
        credit: the pass credit of the spacing rule (see the module docstring).
    """

    def __init__(
        self,
        *,
        workspace: Workspace,
        model: SingleReadingModel,
        planner_cfg: PlannerConfig,
        vehicle_cfg: VehicleConfig,
        coverage_cfg: CoverageConfig,
        noise_cfg: NoiseConfig,
        estimator_cfg: EstimatorConfig,
        credit: CreditKind = "theorem1",
    ) -> None:
        self._frame = TrackFrame(
            vehicle_cfg.polygon,
            planner_cfg.track_heading_deg,
            vehicle_cfg.start_east_m,
            vehicle_cfg.start_north_m,
        )
        self.rule = SpacingRule(model, p2=coverage_cfg.p2, cell_m=coverage_cfg.cell_m, credit=credit)
        self._pc = planner_cfg
        self._vc = vehicle_cfg
        self._cc = coverage_cfg
        self._noise = noise_cfg
        self._est = estimator_cfg
        self._ws = workspace
        self._rows = _Rows.build(workspace, self._frame)
        self._legs: list[Leg] = []
        self._cur: Leg | None = None
        self._done = False
        nr, n = self._rows.n_rows, self._rows.v_m.size
        self._cur_v = np.full(nr, np.nan)  # per row: the current leg's offset where it crossed / will cross
        self._cur_sigma = np.zeros(nr)  # per row: the sigma predicted there
        self._prev_v = np.full(nr, np.nan)
        self._prev_gap = np.full(nr, np.nan)
        self._flown = np.zeros(n)  # per cell: planning credit of the passes flown (MAX-combined)
        self._touched = np.zeros(n, dtype=bool)  # per cell: within sonar range of a flown pass
        self._s_last_m = 0.0
        self._leg_v_planned = math.nan
        self.last_sigma_rows_m: FloatArray = np.zeros(nr)  # predicted sigma per row, for telemetry

    # -------------------------------------------------------------------------------- protocol

    @property
    def kind(self) -> PlannerKind:
        return "adaptive"

    @property
    def frame(self) -> TrackFrame:
        return self._frame

    @property
    def done(self) -> bool:
        return self._done

    @property
    def spacing_m(self) -> float:
        if not self._legs:
            return math.nan
        prev = self._legs[-2].v_m if len(self._legs) > 1 else self._frame.v_min
        return self._legs[-1].v_m - prev

    def current_leg(self) -> Leg | None:
        return self._cur

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        if self._done:
            return None
        if self._cur is not None:
            self._credit_flown_pass(self._cur)
        index = len(self._legs)
        direction = self._frame.first_direction if index == 0 else -self._legs[-1].direction
        margin = self._pc.turn_margin_m
        f = self._frame
        u_start = (f.u_min - margin) if direction > 0 else (f.u_max + margin)
        u_end = (f.u_max + margin) if direction > 0 else (f.u_min - margin)
        if self._legs:
            v_guess = self._legs[-1].v_m + max(self.spacing_m, self.rule.cell_m)
        else:
            v_guess = f.v_min + 0.5 * self.rule.reach_m
        cov0 = self._leg_start_cov(belief, pose_cov, index, f.to_en(u_start, v_guess))
        de, dn = direction * f.along[0], direction * f.along[1]
        yaw = math.atan2(dn, de)
        sig_rows = self._sigma_rows(cov0, yaw, u_start, direction, abs(u_end - u_start), 0.0)
        p, unc = self._planning_state(coverage_map)
        vstar = self.rule.offset(self._rows.v_m, p, unc, self._rows.start, sig_rows)
        if vstar is None:
            self._finish()
            return None
        v = vstar - self._pc.eta_m
        if self._legs:
            v = max(v, self._legs[-1].v_m + self.rule.cell_m)
        prev_v = self._legs[-1].v_m if self._legs else f.v_min
        u_lo, u_hi = f.u_extent(prev_v, v)
        leg = f.make_leg(index, v, direction, u_lo - margin, u_hi + margin)
        self._legs.append(leg)
        self._cur = leg
        self._leg_v_planned = v
        self._cur_v = np.full(self._rows.n_rows, v)
        self._cur_sigma = sig_rows.copy()
        self.last_sigma_rows_m = sig_rows
        self._s_last_m = 0.0
        return leg

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        leg = self._cur
        if leg is None or self._done:
            return leg
        f = self._frame
        u0, u1 = f.leg_u(leg)
        u_now, _ = f.to_uv(belief.east_m, belief.north_m)
        s_now = leg.direction * (float(u_now) - u0)
        length = abs(u1 - u0)
        ds = max(0.0, min(max(s_now, 0.0), length) - self._s_last_m)
        self._s_last_m += ds
        s_rows = leg.direction * (self._rows.u_m - u0)
        ahead = (s_rows > s_now + self.rule.cell_m) & (s_rows <= length)
        if ds <= 0.0 or not np.any(ahead):
            return leg
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        sig_rows = self._sigma_rows(cov, leg.yaw_rad, u0, leg.direction, length, max(s_now, 0.0))
        p, unc = self._planning_state(coverage_map)
        vstar = self.rule.offset(self._rows.v_m, p, unc, self._rows.start, sig_rows, row_mask=ahead)
        if vstar is None:
            return leg
        target = vstar - self._pc.eta_m
        step = FEEDBACK_RATE_M_PER_M * ds
        v_new = leg.v_m + min(max(target - leg.v_m, -step), step)
        lo = self._legs[-2].v_m + self.rule.cell_m if len(self._legs) > 1 else f.v_min
        hi = max(f.v_max, self._leg_v_planned)
        v_new = min(max(v_new, lo), hi)
        self._cur_v[ahead] = v_new
        self._cur_sigma[ahead] = sig_rows[ahead]
        self.last_sigma_rows_m = self._cur_sigma.copy()
        moved = f.make_leg(leg.index, v_new, leg.direction, min(u0, u1), max(u0, u1))
        self._cur = moved
        self._legs[-1] = moved
        return moved

    def planned_tracks(self) -> list[Leg]:
        """The legs so far, then the rest of the survey projected at the current spacing."""
        out = list(self._legs)
        if self._done or not out:
            return out
        spacing = self.spacing_m
        gap0 = self.rule.nadir_gap_m(0.0)
        f = self._frame
        margin = self._pc.turn_margin_m
        v = out[-1].v_m
        direction = out[-1].direction
        idx = out[-1].index
        while spacing > 0.0 and v - gap0 < f.v_max and len(out) < _MAX_LEGS:
            prev, v = v, v + spacing
            direction, idx = -direction, idx + 1
            u_lo, u_hi = f.u_extent(prev, v)
            out.append(f.make_leg(idx, v, direction, u_lo - margin, u_hi + margin, projected=True))
        return out

    # -------------------------------------------------------------------------------- internals

    def _finish(self) -> None:
        self._done = True
        self._cur = None

    def _leg_start_cov(
        self, belief: PoseBelief, pose_cov: FloatArray | None, index: int, start_en: tuple[float, float]
    ) -> FloatArray:
        """Predicted (east, north, yaw) covariance at the next leg's start."""
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        d_e, d_n = start_en[0] - belief.east_m, start_en[1] - belief.north_m
        chord = math.hypot(d_e, d_n)
        # The turn is roughly a half circle over the chord: pi/2 times as long, the same net displacement.
        t_turn = 0.5 * math.pi * chord / self._vc.speed_mps
        k = max(1, math.ceil(t_turn / self._est.keyframe_s))
        for _ in range(k):
            cov = propagate_pose_cov(cov, d_e / k, d_n / k, t_turn / k, self._noise, self._est.keyframe_s)
        if surfaces_before_leg(index, self._pc.surface_every_tracks):
            n_fixes = max(1.0, math.floor(self._pc.surface_duration_s / self._pc.gps_fix_interval_s))
            var = self._noise.gps_sigma_m**2 / n_fixes
            out = np.zeros((3, 3))
            out[0, 0] = out[1, 1] = var
            out[2, 2] = cov[2, 2]
            return out
        return cov

    def _sigma_rows(
        self, cov0: FloatArray, yaw_rad: float, u_start: float, direction: int, length_m: float, s0_m: float
    ) -> FloatArray:
        """Cross-track sigma predicted at each row for a pass from along-track distance ``s0_m`` on."""
        ss, sig = _cross_track_profile(
            cov0, yaw_rad, max(length_m - s0_m, 0.0), self._vc.speed_mps, self._noise, self._est.keyframe_s
        )
        s_rows = direction * (self._rows.u_m - u_start) - s0_m
        out: FloatArray = np.interp(s_rows, ss, sig)
        return out

    def _credit_flown_pass(self, leg: Leg) -> None:
        """Book a finished leg's planning credit and nadir gap, per row, at its offsets and sigmas."""
        rows = self._rows
        u0, u1 = self._frame.leg_u(leg)
        crossed = (rows.u_m >= min(u0, u1)) & (rows.u_m <= max(u0, u1)) & np.isfinite(self._cur_v)
        gaps = np.array([self.rule.nadir_gap_m(float(s)) for s in self._cur_sigma])
        gaps[~crossed] = np.nan
        self._prev_v = np.where(crossed, self._cur_v, np.nan)
        self._prev_gap = gaps
        cell_on = crossed[rows.row]
        delta = rows.v_m[cell_on] - self._cur_v[rows.row[cell_on]]
        sig = self._cur_sigma[rows.row[cell_on]]
        credit = np.empty(delta.size)
        for s in np.unique(sig):
            sel = sig == s
            credit[sel] = self.rule.behind_credit(delta[sel], float(s))
        old = self._flown[cell_on]
        self._flown[cell_on] = 1.0 - (1.0 - old) * (1.0 - credit)
        idx = np.flatnonzero(cell_on)
        self._touched[idx[np.abs(delta) <= self.rule.model.max_range_m]] = True

    def _planning_state(self, coverage_map: CoverageView) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """P per cell (rows order) as the planner sees it, and the cells it must still cover.

        The map's value, capped by the planning credit of the passes flown within sonar range of the cell
        (see the module docstring); cells more than a nadir gap and a cell behind the previous track are
        left behind.
        """
        grid = np.asarray(coverage_map.prob_covered_grid)
        if grid.shape != self._ws.shape:
            raise ValueError(f"coverage grid has shape {grid.shape}, the workspace {self._ws.shape}")
        rows = self._rows
        p = grid.ravel()[rows.flat].astype(np.float64)
        t = self._touched
        p[t] = np.minimum(p[t], self._flown[t])
        unc = p < self.rule.p2 - _COVERED_TOL
        if np.any(np.isfinite(self._prev_v)):
            floor = float(np.nanmin(self._prev_v - self._prev_gap)) - self.rule.cell_m
            unc &= rows.v_m >= floor
        return p, unc


# ---------------------------------------------------------------------------------------------- factory


def make_planner(
    kind: PlannerKind,
    *,
    workspace: Workspace,
    model: SingleReadingModel,
    planner_cfg: PlannerConfig,
    vehicle_cfg: VehicleConfig,
    coverage_cfg: CoverageConfig,
    noise_cfg: NoiseConfig | None = None,
    estimator_cfg: EstimatorConfig | None = None,
    credit: CreditKind = "theorem1",
) -> SurveyPlanner:
    """The planner named by ``MissionConfig.planner`` (``adaptive``, ``zero-error`` or ``worst-case``)."""
    if kind == "adaptive":
        return AdaptivePlanner(
            workspace=workspace,
            model=model,
            planner_cfg=planner_cfg,
            vehicle_cfg=vehicle_cfg,
            coverage_cfg=coverage_cfg,
            noise_cfg=noise_cfg or NoiseConfig(),
            estimator_cfg=estimator_cfg or EstimatorConfig(),
            credit=credit,
        )
    if kind in ("zero-error", "worst-case"):
        return LawnmowerPlanner(
            kind,
            model=model,
            planner_cfg=planner_cfg,
            vehicle_cfg=vehicle_cfg,
            coverage_cfg=coverage_cfg,
            credit=credit,
        )
    raise ValueError(f"unknown planner kind {kind!r}")
