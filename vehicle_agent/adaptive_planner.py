"""The adaptive planner (paper, section 5): legs spaced from the map and the predicted uncertainty.

Per row, v*(row) is the largest offset that
still closes that row's frontier given the cross-track sigma predicted where the leg crosses the row; the
leg follows v*(row) − η row by row, smoothed into the largest profile below every row's limit whose slope
stays within :data:`FEEDBACK_RATE_M_PER_M` (:func:`~vehicle_agent.spacing.lipschitz_envelope`), drawn as a
polyline with a vertex every few metres. Dead-reckoned sigma grows along a leg and boustrophedon legs
alternate direction, so the rows where one leg was most uncertain are those where the next is least: a
tilted or gently curved leg gains there what a straight leg, held at its worst row, gives away.

What the planner credits a flown leg with. Each flown leg is booked per row with an offset and a sigma, and
its planning credit is the Theorem 1 credit (see :mod:`vehicle_agent.spacing`), on both sides of its nadir
(``planner.credit_ahead``), or behind it only, the side toward the frontier (the default). A cell within
sonar range of a flown leg counts with the smaller of the map's value and that credit: the map (Lemma 1)
alone cannot be trusted near a nadir (with P2 = 0.5 it blurs and credits the nadir gap once sigma exceeds
about 2 m). The map still lowers the credit where the estimated track left real holes.

Pairs. A pass never covers its own nadir; behind-only credit leaves every nadir to the next pass, so every
pass must come back to within about 20 m of the previous one. With both sides
credited the spacing rule's ``frontier`` objective keeps a pass B where the previous pass A's far side covers
B's nadir (at most two nadir gaps short of the farthest offset); A's nadir is B's behind side's, and the next
pass jumps a whole swath: the legs come in pairs (on the trial's curve a lawnmower's tracks alternate 20 / 44 m
apart at sigma 0 and 12.5 / 36 m at 10 m, against 20 and 12.5 m behind only). Every cell is still
brought to P2 by the Theorem 1 bound; what changes is that most cells are covered by one pass rather than
two, and that the pass which covers a nadir is the one before or after it, whose error relative to it is far
smaller than either's absolute error. Within one swath of the far edge, cells are planned from behind only:
there only a single pass at the end of the survey, when sigma is largest, would reach them from its far
side; the last pass is placed at or beyond the edge instead, as a lawnmower's is. The lawnmowers follow the
same rule at their one sigma (:func:`~vehicle_agent.spacing.nominal_track_offsets`). Off by
default: with both sides credited the spacing depends less on sigma, so adapting to it buys little over the
worst-case lawnmower in pairs, and most cells rest on a single pass's far side (``docs/results.md``).

The offset and sigma a leg is booked with are read from the map itself, not taken from the plan: until the
next leg starts, nothing but the last flown leg reaches further ahead than its own outer swath edge, where
Lemma 1 is a plain Gaussian tail, P(W >= w_th) = Φ((b − d)/σ) for a cell at cross-track distance d near the
end b of the level set (:func:`swath_edge_fit`). Per row, the two cells around the last crossing of P2 give
the edge (d = b, so the offset the map has the leg at) and its slope the sigma the map used. After a GPS
fix the smoother recomputes the map from the smoothed trajectory (sigma about 1 m along a whole leg instead
of the 3-10 m dead-reckoned at its far end, and the leg moved to where it really was, often by several
metres), and the next leg's credit follows the map. An edge that would put the leg more than three
predicted sigmas off its plan belongs to something else and is not used. Rows whose edge lies outside the
workspace (the last legs) keep the planned offset, with the sigma the planner's own model predicts once the
surfacing's fixes are smoothed in (:func:`smoothed_cross_track_sigma`, a Rauch–Tung–Striebel pass over the
leg; it gives the same ~1 m as the map) when they are, else the planned sigma; at the far edge the leg
before the last one covers its nadir twice over, so the unknown shift is safe there. The map is read again
whenever the next leg is planned or revised, and frozen once that leg starts (its swath then covers the
edge).

Why this rather than taking the map's values outside a nadir band: where a leg's nadir band lies after
smoothing is exactly what the edge tells, and Lemma 1 near a nadir is where the level set is not convex;
booking the smoothed leg with its Theorem 1 credit keeps one rule for every leg.

Finishing leg (``planner.finishing_leg``, off by default): when one leg can bring every cell left to P2 (both
sides credited, within a tenth of the criterion's allowance), the planner flies it as the boustrophedon's
last (the completion machinery of :mod:`vehicle_agent.completion` places it) instead of the spacing rule's
next leg.

Paper mode (``coverage.criterion = "paper"``): the same legs, feedback and surfacing, with the trial's
spacing rule instead (:mod:`vehicle_agent.effective_range`): per row, the effective range of the current
cross-track sigma beyond the covered edge of the map's mean confidence; the boustrophedon ends when the map's
grid mean reaches the completion value or when the next track would lie beyond the far edge, and no
completion legs follow (the trial's planner had none).

Cells left uncovered more than a nadir gap and a cell behind the last leg (per row) are not revisited by
the boustrophedon, and its legs advance by at least one cell per row, which bounds the number of legs.

Completion legs. A survey does not stop while its own map says it is incomplete. Smoothing moves flown
legs (the first leg's dead-reckoned estimate is off by the initial compass error; after the first surfacing
its swath may no longer reach the near edge, and the second leg, planned against the old estimate, may no
longer close its nadir), and the boustrophedon never goes back. So once it has nothing left ahead, the
planner reads the map as it is (after a surfacing's fixes are smoothed in, sigma is about a metre and
Lemma 1 no longer credits a nadir gap) and, while more than 1 − P1 of the cells are below P2, flies
completion legs over them (:mod:`vehicle_agent.completion`: one leg brings as many uncovered cells to P2 as
it can with the same Theorem 1 credit and η as the spacing rule, both sides of its swath credited, centred
in what it must cover; a polyline like any leg, starting at the end where the last leg ended, turning
outside the workspace). Each is planned at the end of the previous leg, replanned by :meth:`revise` after
the surfacing before it (None when the smoothed map is complete: the survey ends without it) and fixed
once started; at most ``PlannerConfig.max_completion_legs`` (the mission's ``max_duration_s`` still
applies). The lawnmowers are fixed baselines and never revisit.

Cells only one pass covers. Every leg leaves a nadir band below P2 for the next leg, and at the paper's
spacings the leg before it covers that band too (with the side ahead of it, which the planning credit
leaves out). Two places have no second pass: the workspace's near edge (only the first leg) and the first
leg's nadir band (only the second leg; nothing flies before the first). There, P2 = 0.5 means the cell is
truly covered about half the time the plan is just met: in 40 two-vehicle missions without GPS
(10 seeds, with and without communication) about nine tenths of the truly uncovered cells lay in those two
strips while the map had them covered. So the first two legs plan the cells no flown leg reaches, even
counting the side ahead of it, for ``planner.single_pass_p2`` (default 0.9: Theorem 1 margin
1.645 sigma instead of 0.674 sigma) and the wider nadir band that leaves. Later legs keep P2 even where
two nadir bands overlap: at the sigma where the spacing has shrunk so far, no single pass reaches 0.9.
``single_pass_p2`` at or below P2 gives the paper's rule.

The far edge is the third such place. Once the last leg lies within a nadir gap of it, behind-only credit
leaves the cells between that leg's nadir band and the edge to a leg of their own, the full length of the
workspace, though the leg before covered them with its side ahead. When they are all the planning state
leaves (within the nadir gap at ``single_pass_p2`` of the last leg), and the map (every pass, both
sides) has them at ``single_pass_p2`` or more, but for a tenth of what the criterion allows uncovered, the
boustrophedon ends there; completion legs follow if the map is not complete.

What this credit leaves unused. Each pass is credited at its own absolute cross-track sigma, as if its error
were independent of its neighbour's, and the coverage map does the same. But adjacent passes carry mostly
the same dead-reckoned drift, and whether a cell between two passes is seen depends on their relative
error. ``scripts/leg_errors.py`` measures both on ``configs/two_vehicles.toml``, seeds 1-4, 145 passes:

- the estimate's cross-track sigma, 4.3 m on average;
- its true error, 3.9 m rms;
- the error relative to the previous pass, 2.2 m rms.

A lawnmower at one small sigma, chosen with hindsight, gets that slack in the interior. Its truth misses
lie at the near edge and in the first leg's nadir band, where only one pass reaches. This rule does not get
the slack, because its guarantee is stated on each cell's marginal probability. To use it, the map and this
rule alike would need the joint distribution of the passes that reach a cell.

Surfacing on demand. Without fixes the dead-reckoned sigma grows without bound, and the spacing with it
shrinks (Theorem 1's band closes at sigma = 15.6 m for P2 = 0.5): a vehicle alone at sigma 12 m advances a
few metres per leg. With ``planner.surface_above_sigma_m`` > 0, :meth:`AdaptivePlanner.next_leg`
predicts the cross-track sigma of the next leg (a completion leg too) without fixes and, if it would
exceed the bound anywhere, surfaces for fixes before that leg (as ``surface_every_tracks`` does) and plans
the leg with them.

Planning and feedback. :meth:`AdaptivePlanner.next_leg` plans the next leg at the end of the current one,
predicting the GPS fixes of a surfacing before it; :meth:`AdaptivePlanner.revise` replans it once those fixes
(and the smoothing they bring) have happened, before the leg starts; :meth:`AdaptivePlanner.update` is the
real-time feedback on the leg: the rows still ahead get v*(row) − η with the sigma predicted from the
current estimate, and each row moves by at most 0.1 m per metre travelled, the leg ahead starting from the
vehicle's point on it with a slope of at most 0.1.

Not thread-safe; owned by the vehicle's mission thread. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

from fleet.config import (
    CoverageConfig,
    EstimatorConfig,
    NoiseConfig,
    PlannerConfig,
    PlannerKind,
    VehicleConfig,
)
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.completion import CompletionPlan, completion_leg
from vehicle_agent.effective_range import EffectiveRange, EffectiveRangeRule
from vehicle_agent.planner import FEEDBACK_RATE_M_PER_M, CoverageView, surfaces_before_leg
from vehicle_agent.planning_kernels import window_bounds
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.spacing import (
    COVERED_TOL,
    MAX_LEGS,
    CreditKind,
    SpacingRule,
    lipschitz_envelope,
)
from vehicle_agent.track_frame import Leg, TrackFrame
from vehicle_agent.uncertainty import (
    cross_track_profile,
    smoothed_cross_track_sigma,
    turn_pose_cov,
    world_pose_cov,
)
from vehicle_agent.workspace import Workspace

__all__ = ["AdaptivePlanner", "swath_edge_fit"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_KNOT_SPACING_M: Final = 5.0  # along-track spacing of a polyline leg's vertices
_EDGE_SIGMAS: Final = 3.0  # the map may put a flown leg at most this many predicted sigmas off its plan
_EDGE_P_CLIP: Final = 1e-6  # P clipped to [c, 1 - c] before Φ⁻¹ in the edge fit


# ---------------------------------------------------------------------------------------------- adaptive


@dataclass(frozen=True)
class _Rows:
    """The workspace's cells grouped in rows across track (u-bins one cell wide), ascending v in each."""

    flat: IntArray  # (n,) index into the raveled (nx, ny) grid
    v_m: FloatArray  # (n,)
    row: IntArray  # (n,)
    start: IntArray  # (n_rows + 1,)
    u_m: FloatArray  # (n_rows,) along-track centre of each row, ascending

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


def swath_edge_fit(
    v_m: FloatArray, p: FloatArray, row_start: IntArray, limit_m: FloatArray, p2: float
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
    """Per row, the outer edge of the covered cells below ``limit_m`` as a Gaussian tail: where and how wide.

    With j the outermost cell of the row with P >= p2 and v <= limit, and z = Φ⁻¹(P), the straight line
    through the z values of cells j and j + 1 gives the edge (z = 0: P = 1/2) and its width
    sigma = Δv / Δz. For the outer swath edge of a pass, Lemma 1 is P = Φ((b − d)/σ), so the edge lies at
    cross-track distance b from the pass and the width is the pass's sigma.

    Args:
        v_m, p: (n,) per cell, grouped by row and ascending in v within a row.
        row_start: (n_rows + 1,) index of each row's first cell, then n; no row is empty.
        limit_m: (n_rows,) cells above this offset are ignored (-inf: the whole row is).
        p2: the covered threshold.

    Returns:
        edge_m, sigma_m: (n_rows,) (meaningless where not ``ok``).
        ok: (n_rows,) the row has such a cell and a next one inside the row, below p2.
        resolved: (n_rows,) neither cell is saturated (sigma is then exact, else an upper bound).
    """
    n = v_m.size
    starts, ends = row_start[:-1], row_start[1:]
    row_of = np.repeat(np.arange(starts.size), np.diff(row_start))
    covered = (p >= p2 - COVERED_TOL) & (v_m <= limit_m[row_of])
    last = np.maximum.reduceat(np.where(covered, np.arange(n), -1), starts)
    ok = (last >= starts) & (last + 1 < ends)
    j = np.where(ok, last, 0)
    j1 = np.minimum(j + 1, n - 1)
    ok &= p[j1] < p2 - COVERED_TOL
    z0 = ndtri(np.clip(p[j], _EDGE_P_CLIP, 1.0 - _EDGE_P_CLIP))
    z1 = ndtri(np.clip(p[j1], _EDGE_P_CLIP, 1.0 - _EDGE_P_CLIP))
    dz = np.where(ok & (z0 - z1 > 0.0), z0 - z1, 1.0)
    dv = v_m[j1] - v_m[j]
    sigma: FloatArray = dv / dz
    edge: FloatArray = v_m[j] + dv * z0 / dz
    z_sat = float(ndtri(1.0 - _EDGE_P_CLIP)) - 1e-9
    resolved = ok & (np.abs(z0) < z_sat) & (np.abs(z1) < z_sat)
    return edge, sigma, ok, resolved


@dataclass
class _Booked:
    """A flown leg as booked for planning, per row (NaN where the leg did not cross the row)."""

    v_plan_m: FloatArray  # (n_rows,) the offset it was flown at
    sigma_plan_m: FloatArray  # (n_rows,) the sigma predicted there
    v_used_m: FloatArray  # (n_rows,) the offset its credit is computed at (read from the map)
    sigma_used_m: FloatArray  # (n_rows,) the sigma its credit is computed with (read from the map)
    sigma_smoothed_m: FloatArray  # (n_rows,) the sigma predicted once the next surfacing's fixes are in


class AdaptivePlanner:
    """The adaptive boustrophedon planner (paper, section 5): per-row spacing from the map and predicted sigma.

    See the module docstring: :meth:`next_leg` plans, :meth:`revise` replans before the leg starts (after a
    surfacing), :meth:`update` is the real-time feedback on the leg.

    Args:
        workspace: the map's workspace (cell grid and mask).
        model: the single-reading model.
        planner_cfg, vehicle_cfg, coverage_cfg, noise_cfg, estimator_cfg: the mission's config sections.
        credit: the pass credit of the spacing rule (see :mod:`vehicle_agent.spacing`).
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
        self.rule = SpacingRule(
            model,
            p2=coverage_cfg.p2,
            cell_m=coverage_cfg.cell_m,
            credit=credit,
            objective="frontier" if planner_cfg.credit_ahead else "farthest",
        )
        # Paper mode: the trial's spacing rule (r_eff beyond the covered edge) instead of the Theorem 1 rule.
        self._paper: EffectiveRangeRule | None = None
        if coverage_cfg.criterion == "paper":
            reff = EffectiveRange(model.curve, coverage_cfg.effective_range_threshold, self.rule.step_m)
            self._paper = EffectiveRangeRule(reff, coverage_cfg.completion_value)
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
        # The current leg, per row: its offset where it crosses the row (NaN: it does not), the sigma
        # predicted there, and the highest offset the feedback may move it to.
        self._cur_v = np.full(nr, np.nan)
        self._cur_sigma = np.zeros(nr)
        self._cur_hi = np.full(nr, np.inf)
        self._knots_u = np.zeros(0)  # the current leg's vertices (u ascending, v)
        self._knots_v = np.zeros(0)
        self._started = False  # the feedback has run on the current leg: the last flown leg is frozen
        self._fixed = False  # the current leg is a finishing leg (no feedback)
        # The current leg's plan: start covariance (east, north, yaw), yaw, u at the start, direction, length.
        self._cur_start: tuple[FloatArray, float, float, int, float] = (np.eye(3), 0.0, 0.0, 1, 0.0)
        self._last: _Booked | None = None
        self._base = np.zeros(n)  # per cell: planning credit of the legs flown before the last one
        self._base_touched = np.zeros(n, dtype=bool)  # per cell: within sonar range of one of them
        self._last_credit = np.zeros(n)
        self._last_touched = np.zeros(n, dtype=bool)
        # Per cell: credit of the flown legs on both sides of each (what reaches a cell at all), and the P2
        # the planner asks of a cell no flown leg reaches (see the module docstring, single-pass cells).
        self._base_full = np.zeros(n)
        self._last_full = np.zeros(n)
        self._p_single = max(planner_cfg.single_pass_p2, coverage_cfg.p2)
        self._surface_on_demand: set[int] = set()  # legs before which the predicted sigma asked for fixes
        self._s_last_m = 0.0
        self.last_sigma_rows_m: FloatArray = np.zeros(nr)  # predicted sigma per row, for telemetry
        # Completion legs (see :mod:`vehicle_agent.completion`): flown once the boustrophedon has ended.
        self._completing = False
        self._completion_started = False
        self._first_completion: int | None = None  # index of the first completion leg
        self.completion_covers: BoolArray = np.zeros(n, dtype=bool)  # cells the last one is planned to cover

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
    def planning_sigma(self) -> None:
        return None  # the sigma is predicted per row and leg, not fixed

    @property
    def spacing_m(self) -> float:
        """Offset of the last boustrophedon leg from the one before it; completion legs do not count."""
        legs = self._legs if self._first_completion is None else self._legs[: self._first_completion]
        if not legs:
            return math.nan
        prev = legs[-2].v_m if len(legs) > 1 else self._frame.v_min
        return legs[-1].v_m - prev

    def current_leg(self) -> Leg | None:
        return self._cur

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        if self._done:
            return None
        index = len(self._legs)
        direction = self._frame.first_direction if index == 0 else -self._legs[-1].direction
        if self._fixed and self._cur is not None:
            # The finishing leg was the boustrophedon's last: what its map still shows is for completion legs.
            self._book(self._cur)
            self._fixed = False
            self._completing = True
            self._first_completion = index
        if self._completing:
            self._completion_started = False
            if self._needs_fixes(belief, pose_cov, index, direction):
                self._surface_on_demand.add(index)
            return self._plan_completion(belief, coverage_map, pose_cov, index, direction, fixes_ahead=True)
        if self._cur is not None:
            self._book(self._cur)
        if self._needs_fixes(belief, pose_cov, index, direction):
            self._surface_on_demand.add(index)
        return self._plan(belief, coverage_map, pose_cov, index, direction, fixes_ahead=True)

    def surfaces_before(self, leg_index: int) -> bool:
        """After every ``surface_every_tracks``-th leg, and before a leg whose predicted cross-track sigma
        would exceed ``planner.surface_above_sigma_m`` without fixes."""
        return surfaces_before_leg(leg_index, self._pc.surface_every_tracks) or leg_index in self._surface_on_demand

    def _needs_fixes(self, belief: PoseBelief, pose_cov: FloatArray | None, index: int, direction: int) -> bool:
        """Whether leg ``index`` flown without fixes first would end with more than the sigma bound."""
        bound = self._pc.surface_above_sigma_m
        if bound <= 0.0 or index == 0 or self.surfaces_before(index):
            return False
        f, margin = self._frame, self._pc.turn_margin_m
        u_start = (f.u_min - margin) if direction > 0 else (f.u_max + margin)
        u_end = (f.u_max + margin) if direction > 0 else (f.u_min - margin)
        v_guess = self._legs[-1].v_m + max(self.spacing_m, self.rule.cell_m) if self._legs else f.v_min
        cov0 = self._leg_start_cov(belief, pose_cov, index, f.to_en(u_start, v_guess), False)
        yaw = math.atan2(direction * f.along[1], direction * f.along[0])
        sig = self._sigma_rows(cov0, yaw, u_start, direction, abs(u_end - u_start), 0.0)
        return bool(np.max(sig) > bound)

    def revise(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        leg = self._cur
        if leg is None or self._done:
            return leg
        if self._completing:
            if self._completion_started:
                return leg
            return self._plan_completion(
                belief, coverage_map, pose_cov, leg.index, leg.direction, fixes_ahead=False
            )
        if self._started:
            return leg
        return self._plan(belief, coverage_map, pose_cov, leg.index, leg.direction, fixes_ahead=False)

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        leg = self._cur
        if leg is None or self._done:
            return leg
        if self._completing:
            # A completion leg is fixed once started: it is centred on what it must cover (no frontier to
            # track), and the map after the next surfacing decides what is left.
            self._completion_started = True
            return leg
        self._started = True
        if self._fixed:
            return leg  # a finishing leg is centred on what it must cover: it does not track a frontier
        f, rows, rate = self._frame, self._rows, FEEDBACK_RATE_M_PER_M
        u0, u1 = f.leg_u(leg)
        u_now, _ = f.to_uv(belief.east_m, belief.north_m)
        s_now = leg.direction * (float(u_now) - u0)
        length = abs(u1 - u0)
        s_on = min(max(s_now, 0.0), length)
        ds = max(0.0, s_on - self._s_last_m)
        self._s_last_m += ds
        s_rows = leg.direction * (rows.u_m - u0)
        ahead = (s_rows > s_now + self.rule.cell_m) & (s_rows <= length) & np.isfinite(self._cur_v)
        if ds <= 0.0 or not np.any(ahead):
            return leg
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        if self._paper is not None:
            sig_rows = self._sigma_now(belief, pose_cov, leg.yaw_rad)
        else:
            sig_rows = self._sigma_rows(cov, leg.yaw_rad, u0, leg.direction, length, max(s_now, 0.0))
        if self._paper is not None:
            vstar = self._paper_offsets(coverage_map, sig_rows, ahead)
        else:
            p, unc, tgt = self._planning_state(coverage_map, leg.index)
            vstar = self.rule.offsets(rows.v_m, p, unc, rows.start, sig_rows, row_mask=ahead, target=tgt)
        target = np.where(np.isfinite(vstar), vstar - self._pc.eta_m, np.inf)[ahead]
        if not np.any(np.isfinite(target)):
            return leg
        u_ahead = rows.u_m[ahead]
        step = rate * ds
        w_old = self._cur_v[ahead]
        w = np.clip(lipschitz_envelope(u_ahead, target, rate), w_old - step, w_old + step)
        w = np.minimum(np.maximum(w, self._lower_rows()[ahead]), self._cur_hi[ahead])
        # The leg ahead starts from the vehicle's point on it and rises no faster than the rate allows.
        u_anchor = u0 + leg.direction * s_on
        v_anchor = float(np.interp(u_anchor, self._knots_u, self._knots_v))
        w = np.minimum(w, v_anchor + rate * np.abs(u_ahead - u_anchor))
        ku, kv = self._knots_u, self._knots_v
        if leg.direction > 0:
            behind = ku < u_anchor - 1e-9
            nu, nv = _profile_knots(u_ahead, w, None, u_anchor, float(ku[-1]), fix_lo=v_anchor)
        else:
            behind = ku > u_anchor + 1e-9
            nu, nv = _profile_knots(u_ahead, w, None, float(ku[0]), u_anchor, fix_hi=v_anchor)
        knots_u = np.concatenate((ku[behind], nu))
        knots_v = np.concatenate((kv[behind], nv))
        order = np.argsort(knots_u, kind="stable")
        self._knots_u, self._knots_v = knots_u[order], knots_v[order]
        self._cur_v[ahead] = np.interp(u_ahead, self._knots_u, self._knots_v)
        self._cur_sigma[ahead] = sig_rows[ahead]
        self.last_sigma_rows_m = self._cur_sigma.copy()
        moved = self._make_leg(leg.index, leg.direction)
        self._cur = moved
        self._legs[-1] = moved
        return moved

    def planned_tracks(self) -> list[Leg]:
        """The legs so far, then the rest of the survey projected (straight) at the current spacing."""
        out = list(self._legs)
        if self._done or self._completing or not out:
            return out
        spacing = self.spacing_m
        gap0 = self.rule.nadir_gap_m(0.0)
        f = self._frame
        margin = self._pc.turn_margin_m
        v = out[-1].v_m
        direction = out[-1].direction
        idx = out[-1].index
        while spacing > 0.0 and v - gap0 < f.v_max and len(out) < MAX_LEGS:
            prev, v = v, v + spacing
            direction, idx = -direction, idx + 1
            u_lo, u_hi = f.u_extent(prev, v)
            out.append(f.make_leg(idx, v, direction, u_lo - margin, u_hi + margin, projected=True))
        return out

    # -------------------------------------------------------------------------------- planning

    def _plan(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        pose_cov: FloatArray | None,
        index: int,
        direction: int,
        *,
        fixes_ahead: bool,
    ) -> Leg | None:
        """Plan leg ``index`` from scratch: per-row v*(row) − η, rate-limited in u, at least a cell ahead."""
        f, rows, margin = self._frame, self._rows, self._pc.turn_margin_m
        u_start = (f.u_min - margin) if direction > 0 else (f.u_max + margin)
        u_end = (f.u_max + margin) if direction > 0 else (f.u_min - margin)
        if self._cur is not None and index == self._cur.index:
            v_guess = float(f.leg_offsets(self._cur, np.array(u_start)))
        elif self._legs:
            v_guess = self._legs[-1].v_m + max(self.spacing_m, self.rule.cell_m)
        else:
            v_guess = f.v_min + 0.5 * self.rule.reach_m
        cov0 = self._leg_start_cov(belief, pose_cov, index, f.to_en(u_start, v_guess), fixes_ahead)
        yaw = math.atan2(direction * f.along[1], direction * f.along[0])
        if self._paper is not None:
            sig_rows = self._sigma_now(belief, pose_cov, yaw)
        else:
            sig_rows = self._sigma_rows(cov0, yaw, u_start, direction, abs(u_end - u_start), 0.0)
        # Before the leg, a surfacing's fixes are in the map once the guidance asks for a revision.
        smoothed = not fixes_ahead and self.surfaces_before(index)
        if self._paper is not None:
            vstar = self._paper_offsets(coverage_map, sig_rows, None)
            p, unc = np.zeros(0), np.zeros(0, dtype=bool)
        else:
            p, unc, tgt = self._planning_state(coverage_map, index, smoothed=smoothed)
            vstar = self.rule.offsets(rows.v_m, p, unc, rows.start, sig_rows, target=tgt)
            if self._only_last_nadir_left(coverage_map, unc):
                vstar = np.full(rows.n_rows, np.nan)
        if not np.any(np.isfinite(vstar)):
            if index < len(self._legs):
                del self._legs[index:]  # a revision found nothing left: the leg is not flown
            return self._plan_completion(belief, coverage_map, pose_cov, index, direction, fixes_ahead=fixes_ahead)
        finish = self._finishing_plan(p, unc, sig_rows) if self._pc.finishing_leg and self._paper is None else None
        self._fixed = finish is not None
        if finish is not None:
            self._knots_u = np.concatenate(([min(u_start, u_end)], finish.knots_u_m, [max(u_start, u_end)]))
            self._knots_v = np.concatenate(([finish.knots_v_m[0]], finish.knots_v_m, [finish.knots_v_m[-1]]))
            self._cur_v = np.interp(rows.u_m, self._knots_u, self._knots_v)
        else:
            target = np.where(np.isfinite(vstar), vstar - self._pc.eta_m, np.inf)
            lower = self._lower_rows()
            prof = np.maximum(lipschitz_envelope(rows.u_m, target, FEEDBACK_RATE_M_PER_M), lower)
            prev_lo = float(np.nanmin(self._last.v_plan_m)) if self._last is not None else f.v_min
            u_lo, u_hi = f.u_extent(prev_lo, float(prof.max()))
            self._knots_u, self._knots_v = _profile_knots(rows.u_m, prof, lower, u_lo - margin, u_hi + margin)
            inside = (rows.u_m >= u_lo - margin) & (rows.u_m <= u_hi + margin)
            self._cur_v = np.where(inside, np.interp(rows.u_m, self._knots_u, self._knots_v), np.nan)
        self._cur_hi = np.maximum(self._cur_v, f.v_max)
        self._cur_sigma = sig_rows.copy()
        self._cur_start = (cov0, yaw, u_start, direction, abs(u_end - u_start))
        self.last_sigma_rows_m = sig_rows
        self._s_last_m = 0.0
        self._started = False
        leg = self._make_leg(index, direction)
        if index < len(self._legs):
            self._legs[index] = leg
        else:
            self._legs.append(leg)
        self._cur = leg
        return leg

    def _only_last_nadir_left(self, coverage_map: CoverageView, unc: BoolArray) -> bool:
        """Whether all the planning state leaves uncovered lies in the last flown leg's nadir band, where the
        map has it at ``planner.single_pass_p2`` or more: the boustrophedon is over.

        Behind-only credit never counts a leg's side ahead, so once the last leg is within a nadir gap of the
        far edge, the cells between its nadir band and the edge would ask for one more leg of the full
        length. The leg before covered them with its side ahead, and the map (every pass, both sides)
        says so; they are then held to the standard of the near edge's cells, which only one pass reaches:
        the band is the one that standard leaves (the nadir gap at ``single_pass_p2``), and the map must
        have them at ``single_pass_p2``, but for a tenth of what the criterion allows uncovered (as a
        finishing leg may leave). Anywhere but at the far edge the cells ahead of the last leg's nadir band
        are left too, and this is False.
        """
        b = self._last
        p_single = self._pc.single_pass_p2
        if b is None or not np.any(unc) or p_single <= self._cc.p2:
            return False
        rows = self._rows
        r = rows.row[unc]
        gaps = self.rule.nadir_gaps_m(b.sigma_used_m[r], p_single)
        band = np.abs(rows.v_m[unc] - b.v_used_m[r]) <= gaps + self.rule.cell_m
        if not np.all(band):  # NaN offsets (rows the leg did not cross) are not in its band
            return False
        grid = np.asarray(coverage_map.prob_covered_grid)
        short = int(np.count_nonzero(grid.ravel()[rows.flat[unc]] < p_single - COVERED_TOL))
        return short <= self._finishing_allowance()

    def _finishing_allowance(self) -> float:
        """How many cells the survey's last leg may leave short: a tenth of what the criterion allows."""
        return 0.1 * (1.0 - self._cc.p1) * self._rows.v_m.size

    def _paper_offsets(
        self, coverage_map: CoverageView, sig_rows: FloatArray, row_mask: BoolArray | None
    ) -> FloatArray:
        """Paper mode's v*(row): r_eff beyond the covered edge; all NaN when the survey is over.

        Over when the map meets the criterion (the grid mean of mean confidence reaches the completion
        value), or, as the trial's planner stopped, when the next track would lie beyond the far edge in
        every row.
        """
        assert self._paper is not None
        grid = np.asarray(coverage_map.mean_confidence_grid)
        if grid.shape != self._ws.shape:
            raise ValueError(f"coverage grid has shape {grid.shape}, the workspace {self._ws.shape}")
        rows = self._rows
        mean = grid.ravel()[rows.flat].astype(np.float64)
        nan = np.full(rows.n_rows, np.nan)
        if float(np.mean(mean)) >= self._paper.completion_value:
            return nan
        vstar = self._paper.offsets(rows.v_m, mean, rows.start, rows.u_m, sig_rows, self._frame.v_min, row_mask)
        if row_mask is None and not np.any(vstar[np.isfinite(vstar)] <= self._frame.v_max + 1e-9):
            return nan
        return vstar

    def _finishing_plan(self, p: FloatArray, unc: BoolArray, sig_rows: FloatArray) -> CompletionPlan | None:
        """One leg that covers every cell the planning state still has uncovered (both sides credited), or
        None when no single leg can."""
        n_unc = int(np.count_nonzero(unc))
        rows = self._rows
        if n_unc == 0 or float(np.ptp(rows.v_m[unc])) > 2.0 * self.rule.reach_m:
            return None  # nothing left, or more than one leg's two sides can reach
        plan = completion_leg(
            self.rule,
            rows.v_m,
            p,
            unc,
            rows.row,
            rows.u_m,
            sig_rows,
            eta_m=self._pc.eta_m,
            rate=FEEDBACK_RATE_M_PER_M,
            knot_m=_KNOT_SPACING_M,
        )
        # It may leave a tenth of what the criterion allows uncovered; the rest is kept for what smoothing
        # may still move.
        if plan is None or n_unc - plan.n_covered > self._finishing_allowance():
            return None
        return plan

    def _plan_completion(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        pose_cov: FloatArray | None,
        index: int,
        direction: int,
        *,
        fixes_ahead: bool,
    ) -> Leg | None:
        """Plan completion leg ``index`` over the cells the map still shows uncovered; None: the survey is done.

        Done when the map is complete (more than P1 of its cells covered), when ``max_completion_legs`` have
        been flown, or when no leg reaches any uncovered cell. The map is read as it is: every completion
        leg follows a surfacing whose fixes are smoothed in before :meth:`revise` replans it, and after
        smoothing (sigma about a metre) Lemma 1 no longer credits a nadir gap.
        """
        if index < len(self._legs):
            del self._legs[index:]
        if self._paper is not None:  # the trial's planner flew no completion legs
            self._finish()
            return None
        self._completing = True
        grid = np.asarray(coverage_map.prob_covered_grid)
        if grid.shape != self._ws.shape:
            raise ValueError(f"coverage grid has shape {grid.shape}, the workspace {self._ws.shape}")
        rows = self._rows
        p = grid.ravel()[rows.flat].astype(np.float64)
        unc = p < self.rule.p2 - COVERED_TOL
        flown = index - self._first_completion if self._first_completion is not None else 0
        if float(np.mean(~unc)) > self._cc.p1 or flown >= self._pc.max_completion_legs:
            self._finish()
            return None
        f, margin = self._frame, self._pc.turn_margin_m
        u_start = (f.u_min - margin) if direction > 0 else (f.u_max + margin)
        u_end = (f.u_max + margin) if direction > 0 else (f.u_min - margin)
        v_guess = float(np.mean(rows.v_m[unc]))
        cov0 = self._leg_start_cov(belief, pose_cov, index, f.to_en(u_start, v_guess), fixes_ahead)
        yaw = math.atan2(direction * f.along[1], direction * f.along[0])
        sig_rows = self._sigma_rows(cov0, yaw, u_start, direction, abs(u_end - u_start), 0.0)
        plan = completion_leg(
            self.rule,
            rows.v_m,
            p,
            unc,
            rows.row,
            rows.u_m,
            sig_rows,
            eta_m=self._pc.eta_m,
            rate=FEEDBACK_RATE_M_PER_M,
            knot_m=_KNOT_SPACING_M,
        )
        if plan is None:
            self._finish()
            return None
        if self._first_completion is None:
            self._first_completion = index
        ku = np.concatenate(([min(u_start, u_end)], plan.knots_u_m, [max(u_start, u_end)]))
        kv = np.concatenate(([plan.knots_v_m[0]], plan.knots_v_m, [plan.knots_v_m[-1]]))
        self._knots_u, self._knots_v = ku, kv
        self.last_sigma_rows_m = sig_rows
        self.completion_covers = plan.covers
        leg = self._frame.make_polyline_leg(index, ku, kv, direction, float(np.mean(plan.v_rows_m)))
        self._legs.append(leg)
        self._cur = leg
        return leg

    def _make_leg(self, index: int, direction: int) -> Leg:
        v_mean = float(np.nanmean(self._cur_v)) if np.any(np.isfinite(self._cur_v)) else float(self._knots_v[0])
        return self._frame.make_polyline_leg(index, self._knots_u, self._knots_v, direction, v_mean)

    def _lower_rows(self) -> FloatArray:
        """Per row, the least offset of the current leg: a cell beyond the last flown leg (or the edge)."""
        if self._last is None:
            return np.full(self._rows.n_rows, self._frame.v_min)
        low = self._last.v_plan_m + self.rule.cell_m
        out: FloatArray = np.where(np.isfinite(low), low, self._frame.v_min)
        return out

    def _finish(self) -> None:
        self._done = True
        self._cur = None

    def _leg_start_cov(
        self,
        belief: PoseBelief,
        pose_cov: FloatArray | None,
        index: int,
        start_en: tuple[float, float],
        fixes_ahead: bool,
    ) -> FloatArray:
        """Predicted (east, north, yaw) covariance at the leg's start (with the surfacing's fixes if ahead)."""
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        cov = turn_pose_cov(
            cov, (belief.east_m, belief.north_m), start_en, self._vc.speed_mps, self._noise, self._est.keyframe_s
        )
        if fixes_ahead and self.surfaces_before(index):
            n_fixes = max(1.0, math.floor(self._pc.surface_duration_s / self._pc.gps_fix_interval_s))
            var = self._noise.gps_sigma_m**2 / n_fixes
            out = np.zeros((3, 3))
            out[0, 0] = out[1, 1] = var
            out[2, 2] = cov[2, 2]
            return out
        return cov

    def _sigma_now(self, belief: PoseBelief, pose_cov: FloatArray | None, yaw_rad: float) -> FloatArray:
        """Paper mode: every row gets the current cross-track sigma, as the trial's planner used it (its
        effective range came from the current pose's covariance, not from a prediction along the leg)."""
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        n_vec = np.array([-math.sin(yaw_rad), math.cos(yaw_rad)])
        sigma = math.sqrt(max(float(n_vec @ cov[:2, :2] @ n_vec), 0.0))
        return np.full(self._rows.n_rows, sigma)

    def _sigma_rows(
        self, cov0: FloatArray, yaw_rad: float, u_start: float, direction: int, length_m: float, s0_m: float
    ) -> FloatArray:
        """Cross-track sigma predicted at each row for a pass from along-track distance ``s0_m`` on."""
        ss, sig = cross_track_profile(
            cov0, yaw_rad, max(length_m - s0_m, 0.0), self._vc.speed_mps, self._noise, self._est.keyframe_s
        )
        s_rows = direction * (self._rows.u_m - u_start) - s0_m
        out: FloatArray = np.interp(s_rows, ss, sig)
        return out

    # -------------------------------------------------------------------------------- flown legs

    def _book(self, leg: Leg) -> None:
        """A leg has ended: it becomes the last flown leg, the one before it joins the base credit."""
        del leg  # its per-row offsets and sigmas are the planner's own record
        if self._last is not None:
            self._base = 1.0 - (1.0 - self._base) * (1.0 - self._last_credit)
            self._base_full = 1.0 - (1.0 - self._base_full) * (1.0 - self._last_full)
            self._base_touched |= self._last_touched
        v = self._cur_v.copy()
        s = np.where(np.isfinite(v), self._cur_sigma, np.nan)
        self._last = _Booked(v, s, v.copy(), s.copy(), self._smoothed_sigma_rows(s))
        self._last_credit, self._last_touched, self._last_full = self._credit(v, s)
        self._started = False

    def _smoothed_sigma_rows(self, sigma_plan: FloatArray) -> FloatArray:
        """Per row, the current leg's sigma once the fixes of the surfacing after it are smoothed in.

        The plan's sigma where no surfacing follows the leg (NaN where it does not cross a row).
        """
        if not self.surfaces_before(len(self._legs)):
            return sigma_plan.copy()
        cov0, yaw, u_start, direction, length = self._cur_start
        n_fixes = max(1.0, math.floor(self._pc.surface_duration_s / self._pc.gps_fix_interval_s))
        ss, sig = smoothed_cross_track_sigma(
            cov0,
            yaw,
            length,
            self._vc.speed_mps,
            self._noise,
            self._est.keyframe_s,
            self._noise.gps_sigma_m**2 / n_fixes,
            self._vc.speed_mps * self._pc.surface_duration_s,  # the fixes come while surfaced after the end
        )
        out: FloatArray = np.interp(direction * (self._rows.u_m - u_start), ss, sig)
        return np.where(np.isfinite(sigma_plan), np.minimum(out, sigma_plan), np.nan)

    def _read_last(self, p_map: FloatArray, *, smoothed: bool) -> None:
        """Book the last flown leg at the offset and sigma the map has it at (see the module docstring).

        Rows whose edge cannot be read keep the planned offset, with the predicted smoothed sigma when
        ``smoothed`` (the fixes after the leg are in the map), else the planned sigma.
        """
        b = self._last
        if b is None:
            return
        rule = self.rule
        crossed = np.isfinite(b.v_plan_m)
        spread = _EDGE_SIGMAS * np.where(crossed, b.sigma_plan_m, 0.0)
        limit = np.where(crossed, b.v_plan_m + rule.reach_m + spread + 2.0 * rule.cell_m, -np.inf)
        edge, sig, ok, resolved = swath_edge_fit(self._rows.v_m, p_map, self._rows.start, limit, rule.p2)
        ok &= crossed
        # An edge that puts the leg implausibly far from its plan belongs to something else: not used.
        ok &= np.abs(edge - rule.reach_m - b.v_plan_m) <= spread + 0.5 * rule.cell_m
        v_map = np.clip(edge - rule.reach_m, b.v_plan_m - spread, b.v_plan_m + spread)
        s_map = np.where(resolved, sig, np.minimum(sig, b.sigma_plan_m))
        b.v_used_m = np.where(ok, v_map, b.v_plan_m)
        b.sigma_used_m = np.where(ok, s_map, b.sigma_smoothed_m if smoothed else b.sigma_plan_m)
        self._last_credit, self._last_touched, self._last_full = self._credit(b.v_used_m, b.sigma_used_m)

    def _credit(self, v_rows: FloatArray, sigma_rows: FloatArray) -> tuple[FloatArray, BoolArray, FloatArray]:
        """One leg at per-row offsets and sigmas: its planning credit (behind only), the cells it reached, and
        its credit on both sides."""
        rows = self._rows
        on = np.isfinite(v_rows)[rows.row]
        delta = rows.v_m[on] - v_rows[rows.row[on]]
        full = np.zeros(rows.v_m.size)
        full[on] = self.rule.credit_cells(delta, sigma_rows[rows.row[on]])
        credit = np.zeros(rows.v_m.size)
        credit[on] = np.where(delta < 0.0, full[on], 0.0)
        touched = np.zeros(rows.v_m.size, dtype=bool)
        touched[np.flatnonzero(on)[np.abs(delta) <= self.rule.model.max_range_m]] = True
        return credit, touched, full

    def _planning_state(
        self, coverage_map: CoverageView, leg_index: int, *, smoothed: bool = False
    ) -> tuple[FloatArray, BoolArray, FloatArray]:
        """P per cell (rows order) as the planner sees it, the cells it must still cover, and their target.

        The map's value, capped by the planning credit of the legs flown within sonar range of the cell
        (see the module docstring); per row, cells more than a nadir gap and a cell behind the last leg are
        left behind. The target is P2, or ``planner.single_pass_p2`` for a cell that no flown leg reaches
        even on the side ahead of it (the near edge, the first leg's nadir): only the next pass covers it.
        """
        grid = np.asarray(coverage_map.prob_covered_grid)
        if grid.shape != self._ws.shape:
            raise ValueError(f"coverage grid has shape {grid.shape}, the workspace {self._ws.shape}")
        rows = self._rows
        p = grid.ravel()[rows.flat].astype(np.float64)
        if self._last is not None and not self._started:
            self._read_last(p, smoothed=smoothed)
        flown = 1.0 - (1.0 - self._base) * (1.0 - self._last_credit)
        if self._pc.credit_ahead:
            # Both sides, except within one swath of the far edge: cells there that only a pass's far side
            # reaches would have that one pass alone, at the end of the survey, when sigma is largest; they
            # are planned from behind, as the lawnmowers cover them (the last pass at or beyond the edge).
            both = 1.0 - (1.0 - self._base_full) * (1.0 - self._last_full)
            inner = rows.v_m < self._frame.v_max - self.rule.reach_m
            flown = np.where(inner, both, flown)
        t = self._base_touched | self._last_touched
        p[t] = np.minimum(p[t], flown[t])
        unc = p < self.rule.p2 - COVERED_TOL
        b = self._last
        if b is not None and np.any(np.isfinite(b.v_used_m)):
            gaps = np.where(np.isfinite(b.sigma_used_m), self.rule.nadir_gaps_m(b.sigma_used_m), 0.0)
            floor = b.v_used_m - gaps - self.rule.cell_m
            floor = np.where(np.isfinite(floor), floor, np.nanmin(floor))
            unc &= rows.v_m >= floor[rows.row]
        target: FloatArray = np.full(p.shape, self.rule.p2)
        if leg_index <= 1:
            reached = 1.0 - (1.0 - self._base_full) * (1.0 - self._last_full)
            target[reached < self.rule.p2 - COVERED_TOL] = self._p_single
        return p, unc, target


def _profile_knots(
    u_rows: FloatArray,
    upper: FloatArray,
    lower: FloatArray | None,
    u_lo: float,
    u_hi: float,
    *,
    fix_lo: float | None = None,
    fix_hi: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Polyline vertices (u ascending, v) from ``u_lo`` to ``u_hi`` for a per-row profile.

    Vertices lie every :data:`_KNOT_SPACING_M` over the rows inside the span; each takes the smallest
    ``upper`` of the rows within one spacing of it (so the polyline, linear between vertices, stays below
    ``upper`` at every row), but at least the largest ``lower`` there. Beyond the outer rows the polyline is
    constant, unless ``fix_lo`` / ``fix_hi`` pin the value at the span's ends.

    Args:
        u_rows: (k,) ascending row positions; upper, lower: (k,) finite bounds (lower may be None).
        u_lo, u_hi: the span (u_lo < u_hi).
    """
    inside = (u_rows >= u_lo) & (u_rows <= u_hi)
    ur, up = u_rows[inside], upper[inside]
    lo = lower[inside] if lower is not None else np.full(ur.size, -np.inf)
    if ur.size == 0:
        flat = float(np.min(upper)) if upper.size else 0.0
        ends = [fix_lo if fix_lo is not None else flat, fix_hi if fix_hi is not None else flat]
        return np.array([u_lo, u_hi]), np.array(ends)
    m = max(2, math.ceil((ur[-1] - ur[0]) / _KNOT_SPACING_M - 1e-9) + 1)
    ku = np.linspace(ur[0], ur[-1], m) if ur[-1] > ur[0] else np.array([ur[0], ur[0]])
    kv = np.empty(ku.size)
    window_bounds(np.ascontiguousarray(ur, dtype=np.float64), np.ascontiguousarray(up, dtype=np.float64),
                  np.ascontiguousarray(lo, dtype=np.float64), ku, kv)
    us: list[float] = [float(x) for x in ku]
    vs: list[float] = [float(x) for x in kv]
    if u_lo < ku[0] - 1e-9 or fix_lo is not None:
        if u_lo >= ku[0] - 1e-9:
            us, vs = us[1:], vs[1:]
        us.insert(0, u_lo)
        vs.insert(0, fix_lo if fix_lo is not None else float(kv[0]))
    if u_hi > ku[-1] + 1e-9 or fix_hi is not None:
        if u_hi <= ku[-1] + 1e-9:
            us, vs = us[:-1], vs[:-1]
        us.append(u_hi)
        vs.append(fix_hi if fix_hi is not None else float(kv[-1]))
    u, v = np.array(us, dtype=np.float64), np.array(vs, dtype=np.float64)
    # The windows make the slope between vertices exceed the rate by up to a row's worth; lower vertices
    # (the safe direction) until it does not. Pinned ends stay where they are.
    free = np.ones(u.size, dtype=bool)
    free[0] = fix_lo is None
    free[-1] = fix_hi is None
    du = np.diff(u) * FEEDBACK_RATE_M_PER_M
    for i in range(1, u.size):
        if free[i]:
            v[i] = min(v[i], v[i - 1] + du[i - 1])
    for i in range(u.size - 2, -1, -1):
        if free[i]:
            v[i] = min(v[i], v[i + 1] + du[i])
    return u, v
