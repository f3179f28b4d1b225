"""The fixed lawnmower baselines: ``zero-error`` (tracks spaced for no pose error) and ``worst-case``.

The tracks are computed once from the spacing rule of :mod:`vehicle_agent.spacing`; the estimate and the
map are ignored, and a lawnmower never revisits. Not thread-safe; owned by the vehicle's mission thread.
No I/O.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from fleet.config import (
    CoverageConfig,
    PlannerConfig,
    PlannerKind,
    VehicleConfig,
)
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.planner import CoverageView, surfaces_before_leg
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.spacing import (
    CreditKind,
    SpacingRule,
    nominal_track_offsets,
)
from vehicle_agent.track_frame import Leg, TrackFrame

__all__ = ["LawnmowerPlanner"]

FloatArray = npt.NDArray[np.float64]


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
        self._surface_every = planner_cfg.surface_every_tracks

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
        return surfaces_before_leg(leg_index, self._surface_every)

    def planned_tracks(self) -> list[Leg]:
        return list(self._legs)
