"""The fixed lawnmower baselines: ``zero-error`` (tracks spaced for no pose error) and ``worst-case``.

The tracks are computed once from the mode's spacing rule (:mod:`vehicle_agent.spacing`, the adaptive
planner's: with ``planner.credit_ahead`` each pass is credited on both sides and the tracks come in pairs; in
paper mode :func:`~vehicle_agent.effective_range.paper_lawnmower_offsets`) with one planning sigma
for every pass (:mod:`vehicle_agent.sigma_bound`: 0, or the largest cross-track sigma the vehicle can have
under the mission's rules); the estimate and the map are ignored, and a lawnmower never revisits. It follows
the mission's surfacing rules as the adaptive planner does: after every ``surface_every_tracks``-th leg, and
before a leg whose predicted cross-track sigma would exceed ``surface_above_sigma_m`` (that is what makes the
surfacing bound a bound). Not thread-safe; owned by the vehicle's mission thread. No I/O.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from fleet.config import (
    CoverageConfig,
    EstimatorConfig,
    NoiseConfig,
    PlannerConfig,
    PlannerKind,
    VehicleConfig,
)
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.effective_range import EffectiveRange, paper_lawnmower_offsets
from vehicle_agent.planner import CoverageView, surfaces_before_leg
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.sigma_bound import SigmaBound, lawnmower_sigma, nominal_cells
from vehicle_agent.spacing import (
    CreditKind,
    SpacingRule,
    nominal_track_offsets,
)
from vehicle_agent.track_frame import Leg, TrackFrame
from vehicle_agent.uncertainty import leg_sigma_max, turn_pose_cov, world_pose_cov

__all__ = ["LawnmowerPlanner"]

FloatArray = npt.NDArray[np.float64]


class LawnmowerPlanner:
    """A pre-planned lawnmower: ``zero-error`` (sigma 0) or ``worst-case`` (the mission's sigma bound).

    The tracks are computed once, from the spacing rule on a nominal 1-D profile; the estimate and the
    map are ignored (except to decide whether to surface before a leg).

    Attributes:
        sigma: the planning sigma and where it comes from (:func:`~vehicle_agent.sigma_bound.lawnmower_sigma`).
    """

    def __init__(
        self,
        kind: Literal["zero-error", "worst-case"],
        *,
        model: SingleReadingModel,
        planner_cfg: PlannerConfig,
        vehicle_cfg: VehicleConfig,
        coverage_cfg: CoverageConfig,
        noise_cfg: NoiseConfig | None = None,
        estimator_cfg: EstimatorConfig | None = None,
        credit: CreditKind = "theorem1",
    ) -> None:
        self._kind: PlannerKind = kind
        self._noise = noise_cfg or NoiseConfig()
        self._est = estimator_cfg or EstimatorConfig()
        self._pc = planner_cfg
        self._vc = vehicle_cfg
        self._frame = TrackFrame(
            vehicle_cfg.polygon,
            planner_cfg.track_heading_deg,
            vehicle_cfg.start_east_m,
            vehicle_cfg.start_north_m,
        )
        # The adaptive planner's spacing rule at one sigma: with ``planner.credit_ahead`` passes in pairs.
        pairs = planner_cfg.credit_ahead and coverage_cfg.criterion != "paper"
        self.rule = SpacingRule(
            model,
            p2=coverage_cfg.p2,
            cell_m=coverage_cfg.cell_m,
            credit=credit,
            objective="frontier" if pairs else "farthest",
        )
        v_cells = nominal_cells(self._frame, coverage_cfg.cell_m)
        self.profile_v_m = v_cells
        if coverage_cfg.criterion == "paper":
            reff = EffectiveRange(model.curve, coverage_cfg.effective_range_threshold, self.rule.step_m)

            def offsets_for(sigma_m: float) -> list[float]:
                return paper_lawnmower_offsets(reff, self._frame.v_min, self._frame.v_max, sigma_m)
        else:

            def offsets_for(sigma_m: float) -> list[float]:
                return nominal_track_offsets(self.rule, v_cells, sigma_m, planner_cfg.eta_m)[0]

        # The paper rule saturates instead of closing (the trial's code kept its last range).
        limit = math.inf if coverage_cfg.criterion == "paper" else self.rule.single_pass_sigma_limit_m
        self.sigma: SigmaBound = lawnmower_sigma(
            kind,
            offsets_for=offsets_for,
            sigma_limit_m=limit,
            frame=self._frame,
            planner_cfg=planner_cfg,
            vehicle_cfg=vehicle_cfg,
            noise_cfg=self._noise,
            estimator_cfg=self._est,
        )
        self.sigma_m = self.sigma.sigma_m
        offsets = offsets_for(self.sigma_m)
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
        self._surface_every = planner_cfg.surface_every_tracks
        self._surface_on_demand: set[int] = set()  # legs before which the predicted sigma asked for fixes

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

    @property
    def planning_sigma(self) -> SigmaBound:
        return self.sigma

    def current_leg(self) -> Leg | None:
        if self._next == 0 or self._done:
            return None
        return self._legs[self._next - 1]

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        del coverage_map  # a fixed plan
        if self._next >= len(self._legs):
            self._done = True
            return None
        self._next += 1
        leg = self._legs[self._next - 1]
        if self._needs_fixes(belief, pose_cov, leg):
            self._surface_on_demand.add(leg.index)
        return leg

    def _needs_fixes(self, belief: PoseBelief, pose_cov: FloatArray | None, leg: Leg) -> bool:
        """Whether ``leg`` flown without fixes first would see more than ``surface_above_sigma_m``."""
        bound = self._pc.surface_above_sigma_m
        if bound <= 0.0 or leg.index == 0 or self.surfaces_before(leg.index):
            return False
        cov = world_pose_cov(belief, pose_cov, math.radians(self._est.prior_sigma_deg))
        cov = turn_pose_cov(
            cov,
            (belief.east_m, belief.north_m),
            (leg.start_east_m, leg.start_north_m),
            self._vc.speed_mps,
            self._noise,
            self._est.keyframe_s,
        )
        sigma = leg_sigma_max(cov, leg.yaw_rad, leg.length_m, self._vc.speed_mps, self._noise, self._est.keyframe_s)
        return sigma > bound

    def revise(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        del belief, coverage_map, pose_cov
        return self.current_leg()

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        del belief, coverage_map, pose_cov
        return self.current_leg()

    def surfaces_before(self, leg_index: int) -> bool:
        return surfaces_before_leg(leg_index, self._surface_every) or leg_index in self._surface_on_demand

    def planned_tracks(self) -> list[Leg]:
        return list(self._legs)
