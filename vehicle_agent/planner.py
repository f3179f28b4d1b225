"""The survey planners' interface, and the factory that picks one by name.

Three planners plan boustrophedon legs over a convex workspace (the track frame and the legs are in
:mod:`vehicle_agent.track_frame`, the spacing rule, Theorem 1 pass credit and v*(row), in
:mod:`vehicle_agent.spacing`): the two fixed lawnmowers of :mod:`vehicle_agent.lawnmower` and the adaptive
planner of :mod:`vehicle_agent.adaptive_planner`, which spaces its legs from the map and the uncertainty
predicted by :mod:`vehicle_agent.uncertainty`. The guidance and the runners see only
:class:`SurveyPlanner`.

Not thread-safe; owned by the vehicle's mission thread. No I/O.
"""

from __future__ import annotations

from typing import Final, Protocol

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
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.sigma_bound import SigmaBound
from vehicle_agent.spacing import CreditKind
from vehicle_agent.track_frame import Leg, TrackFrame
from vehicle_agent.workspace import Workspace

__all__ = [
    "FEEDBACK_RATE_M_PER_M",
    "CoverageView",
    "SurveyPlanner",
    "make_planner",
    "surfaces_before_leg",
]

FloatArray = npt.NDArray[np.float64]

FEEDBACK_RATE_M_PER_M: Final = 0.1
"""A leg's offset changes by at most this much per metre along it, and the feedback moves it by at most
this much per metre travelled."""


# ---------------------------------------------------------------------------------------------- protocols


class CoverageView(Protocol):
    """What the planner reads of a coverage map (:class:`~vehicle_agent.coverage_map.CoverageMap` has it)."""

    @property
    def prob_covered_grid(self) -> npt.NDArray[np.float32]:
        """(nx, ny) P(W >= w_th) over the workspace's cell box."""
        ...

    @property
    def mean_confidence_grid(self) -> npt.NDArray[np.float32]:
        """(nx, ny) each cell's mean confidence over the workspace's cell box (read in paper mode)."""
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

    @property
    def planning_sigma(self) -> SigmaBound | None:
        """A fixed plan's one planning sigma and where it comes from; None for a planner that adapts."""
        ...

    def current_leg(self) -> Leg | None: ...

    def next_leg(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        """Plan the next leg from the estimate at the end of the current one; None when the survey is done."""
        ...

    def revise(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        """Replan the current leg before it starts (after any surfacing); None when the survey is done."""
        ...

    def update(
        self, belief: PoseBelief, coverage_map: CoverageView, *, pose_cov: FloatArray | None = None
    ) -> Leg | None:
        """Real-time feedback while on a leg; returns the (possibly moved) current leg."""
        ...

    def planned_tracks(self) -> list[Leg]: ...

    def surfaces_before(self, leg_index: int) -> bool:
        """Whether the vehicle surfaces for GPS fixes before leg ``leg_index``."""
        ...


def surfaces_before_leg(leg_index: int, surface_every_tracks: int) -> bool:
    """True when the vehicle surfaces for GPS before leg ``leg_index`` (after every N-th leg; 0 = never)."""
    return surface_every_tracks > 0 and leg_index > 0 and leg_index % surface_every_tracks == 0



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
    from vehicle_agent.adaptive_planner import AdaptivePlanner  # the factory knows its products; they know it
    from vehicle_agent.lawnmower import LawnmowerPlanner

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
            noise_cfg=noise_cfg,
            estimator_cfg=estimator_cfg,
            credit=credit,
        )
    raise ValueError(f"unknown planner kind {kind!r}")
