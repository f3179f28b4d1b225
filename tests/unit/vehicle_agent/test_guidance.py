"""Line-of-sight guidance and the survey state machine, in a kinematic loop on a perfect pose."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pytest

from fleet.config import CoverageConfig, PlannerConfig, VehicleConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.guidance import GuidanceOutput, SurveyGuidance, los_yaw, track_errors
from vehicle_agent.lawnmower import LawnmowerPlanner
from vehicle_agent.planner import CoverageView, surfaces_before_leg
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.track_frame import Leg, TrackFrame

MODEL = SingleReadingModel(SensorCurve.from_csv(FIELD_CURVE), ConfidenceLevels(64, 0.95))
RECT = VehicleConfig(
    workspace="0,0:50,0:50,100:0,100", start_east_m=-10.0, start_north_m=-10.0, start_heading_deg=90.0
)


class NoMap:
    prob_covered_grid = np.zeros((50, 100), np.float32)


def run(
    guidance: SurveyGuidance,
    vehicle: VehicleConfig,
    *,
    dt_s: float = 0.5,
    t_max_s: float = 3000.0,
    estimate_offset: Callable[[float], tuple[float, float]] | None = None,
) -> list[GuidanceOutput]:
    """Unicycle, the yaw following the command at up to the turn-rate limit; the pose known exactly, or off
    by ``estimate_offset(t)`` (east, north) as an estimate a global update moves."""
    e, n = vehicle.start_east_m, vehicle.start_north_m
    yaw = math.radians(90.0 - vehicle.start_heading_deg)
    max_dyaw = math.radians(vehicle.max_turn_rate_dps) * dt_s
    out: list[GuidanceOutput] = []
    for k in itertools.count():
        t = k * dt_s
        de, dn = estimate_offset(t) if estimate_offset is not None else (0.0, 0.0)
        cmd = guidance.step(t, PoseBelief(t, e + de, n + dn, yaw, np.zeros((2, 2))))
        out.append(cmd)
        if cmd.phase == "done" or t > t_max_s:
            break
        yaw = wrap_angle(yaw + min(max(wrap_angle(cmd.yaw_rad - yaw), -max_dyaw), max_dyaw))
        e += cmd.speed_mps * dt_s * math.cos(yaw)
        n += cmd.speed_mps * dt_s * math.sin(yaw)
    return out


def survey(surface_every_tracks: int) -> tuple[LawnmowerPlanner, PlannerConfig, list[GuidanceOutput]]:
    pc = PlannerConfig(surface_every_tracks=surface_every_tracks, surface_duration_s=20.0)
    planner = LawnmowerPlanner(
        "zero-error", model=MODEL, planner_cfg=pc, vehicle_cfg=RECT, coverage_cfg=CoverageConfig()
    )
    guidance = SurveyGuidance(planner, NoMap(), planner_cfg=pc, vehicle_cfg=RECT)
    return planner, pc, run(guidance, RECT)


def phases(outs: list[GuidanceOutput]) -> list[tuple[str, int]]:
    return [(k[0], k[1]) for k, _ in itertools.groupby(outs, key=lambda o: (o.phase, o.leg_index))]


@pytest.mark.parametrize("surface_every_tracks", [0, 1])
def test_follows_a_three_leg_rectangle_survey(surface_every_tracks: int) -> None:
    planner, pc, outs = survey(surface_every_tracks)
    legs = planner.planned_tracks()
    assert len(legs) == 3
    assert outs[-1].phase == "done"
    if surface_every_tracks:
        expect = [("transit", 0), ("leg", 0), ("surfacing", 1), ("transit", 1), ("leg", 1)]
        expect += [("surfacing", 2), ("transit", 2), ("leg", 2), ("done", -1)]
    else:
        expect = [
            ("transit", 0),
            ("leg", 0),
            ("transit", 1),
            ("leg", 1),
            ("transit", 2),
            ("leg", 2),
            ("done", -1),
        ]
    assert phases(outs) == expect
    # Recording only on legs, from (about) the leg start to its end, one pass per leg.
    assert all(o.phase == "leg" for o in outs if o.recording)
    assert sum(o.pass_ended for o in outs) == 3
    for leg in legs:
        on = [o for o in outs if o.leg_index == leg.index and o.phase == "leg"]
        rec = [o for o in on if o.recording]
        assert rec[0].along_track_m < 2.0 and rec[-1].along_track_m > leg.length_m - 1.0
        assert len(rec) == len(on)  # aligned from the start: no dropout on the leg
        # Cross-track error inside the workspace (past the turn margin) after settling.
        inside = [
            o.cross_track_m
            for o in on
            if pc.turn_margin_m <= o.along_track_m <= leg.length_m - pc.turn_margin_m
        ]
        assert max(abs(x) for x in inside) < 1.0
    # Surfacing: surface=True only while surfacing (and when done), for surface_duration_s per leg.
    surf = [o for o in outs if o.surface and o.phase != "done"]
    assert all(o.phase == "surfacing" for o in surf)
    assert len(surf) * 0.5 == pytest.approx(surface_every_tracks * 2 * pc.surface_duration_s, abs=1.0)
    assert outs[-1].speed_mps == 0.0 and outs[-1].surface and not outs[-1].recording


def test_los_yaw_and_track_errors() -> None:
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    leg = frame.make_leg(0, 20.0, 1, -15.0, 115.0)  # northbound along x = 20
    assert leg.yaw_rad == pytest.approx(math.pi / 2)
    assert track_errors(20.0, 0.0, leg) == pytest.approx((15.0, 0.0))
    assert track_errors(17.0, 10.0, leg) == pytest.approx((25.0, 3.0))  # west of a northbound leg: left
    assert los_yaw(20.0, 50.0, leg, 8.0) == pytest.approx(math.pi / 2)
    assert los_yaw(17.0, 50.0, leg, 8.0) == pytest.approx(math.pi / 2 - math.atan(3.0 / 8.0))
    assert los_yaw(28.0, 50.0, leg, 8.0) == pytest.approx(3.0 * math.pi / 4)  # right of the leg: turn left
    assert los_yaw(20.0, 50.0, leg, 8.0, integral_m=8.0) == pytest.approx(math.pi / 4)


@dataclass
class CountingPlanner:
    """A stand-in planner: one fixed leg, counting the feedback calls and the revisions before the leg."""

    leg: Leg
    updates: list[float] = field(default_factory=list)
    revisions: list[float] = field(default_factory=list)
    served: bool = False
    surface_every: int = 0

    kind = "adaptive"
    spacing_m = 20.0
    done = False

    def current_leg(self) -> Leg | None:
        return self.leg if self.served else None

    def next_leg(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        if self.served:
            self.served = False
            return None
        self.served = True
        return self.leg

    def revise(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        self.revisions.append(belief.t_s)
        return self.leg

    def update(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        self.updates.append(belief.t_s)
        return self.leg

    def planned_tracks(self) -> list[Leg]:
        return [self.leg]

    def surfaces_before(self, leg_index: int) -> bool:
        return surfaces_before_leg(leg_index, self.surface_every)


@pytest.mark.parametrize("surface_every_tracks", [0, 1])
def test_feedback_on_the_leg_and_revisions_in_transit_are_requested_periodically(surface_every_tracks: int) -> None:
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    legs = [frame.make_leg(0, 0.0, 1, -15.0, 115.0), frame.make_leg(1, 20.0, -1, -15.0, 115.0)]
    planner = SequencePlanner(legs)
    planner.surface_every = surface_every_tracks
    guidance = SurveyGuidance(
        planner,  # type: ignore[arg-type]
        NoMap(),
        planner_cfg=PlannerConfig(surface_every_tracks=surface_every_tracks, surface_duration_s=20.0),
        vehicle_cfg=RECT,
        update_interval_s=5.0,
    )
    outs = run(guidance, RECT)
    assert outs[-1].phase == "done"
    # The phase each step started in (the one before it) and the one it ended in.
    before = {b.t_s: a.phase for a, b in itertools.pairwise(outs)}
    after = {o.t_s: o.phase for o in outs}
    # Feedback only on a leg, revisions only in transit: never while surfacing.
    assert planner.updates and all(before[t] == "leg" for t in planner.updates)
    assert planner.revisions and all(
        before.get(t, "transit") in ("transit", "surfacing") and after[t] in ("transit", "leg")
        for t in planner.revisions
    )
    for leg in legs:
        on = [o.t_s for o in outs if o.phase == "leg" and o.leg_index == leg.index]
        ups = [t for t in planner.updates if on[0] <= t <= on[-1]]
        assert np.diff(ups) == pytest.approx(5.0)
        assert len(ups) == pytest.approx((on[-1] - on[0]) / 5.0, abs=1.5)
        pre = [o.t_s for o in outs if o.phase == "transit" and o.leg_index == leg.index]
        revs = [t for t in planner.revisions if pre[0] <= t <= pre[-1]]
        assert revs and np.all(np.diff(revs) >= 5.0 - 1e-9)
    if surface_every_tracks:
        # The first revision of leg 1 comes as the surfacing ends, with its fixes in the map.
        end_surf = max(o.t_s for o in outs if o.phase == "surfacing")
        assert min(t for t in planner.revisions if t > end_surf) == pytest.approx(end_surf + 0.5)


@dataclass
class SequencePlanner(CountingPlanner):
    """A stand-in planner serving a list of legs; ``revise`` may move or cancel the current one."""

    legs: list[Leg] = field(default_factory=list)
    revised_leg: Leg | None = None
    cancel: bool = False
    i: int = -1

    def __init__(self, legs: list[Leg], *, revised_leg: Leg | None = None, cancel: bool = False) -> None:
        super().__init__(legs[0])
        self.legs, self.revised_leg, self.cancel, self.i = legs, revised_leg, cancel, -1

    def current_leg(self) -> Leg | None:
        return self.legs[self.i] if 0 <= self.i < len(self.legs) else None

    def next_leg(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        self.i += 1
        return self.current_leg()

    def revise(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        self.revisions.append(belief.t_s)
        if self.cancel:
            self.i = len(self.legs)
        elif self.revised_leg is not None and self.current_leg() is not None:
            self.legs[self.i] = self.revised_leg
        return self.current_leg()

    def update(
        self,
        belief: PoseBelief,
        coverage_map: CoverageView,
        *,
        pose_cov: npt.NDArray[np.float64] | None = None,
    ) -> Leg | None:
        self.updates.append(belief.t_s)
        return self.current_leg()

    def planned_tracks(self) -> list[Leg]:
        return list(self.legs)


def test_a_revised_leg_is_followed_and_a_cancelled_one_ends_the_mission() -> None:
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    pc = PlannerConfig(surface_every_tracks=0)
    moved = frame.make_leg(0, 25.0, 1, -15.0, 115.0)
    planner = SequencePlanner([frame.make_leg(0, 20.0, 1, -15.0, 115.0)], revised_leg=moved)
    outs = run(SurveyGuidance(planner, NoMap(), planner_cfg=pc, vehicle_cfg=RECT), RECT)  # type: ignore[arg-type]
    assert outs[-1].phase == "done" and planner.revisions
    on = [o for o in outs if o.phase == "leg"]
    assert on and all(o.recording for o in on if o.along_track_m >= pc.turn_margin_m)
    assert max(abs(o.cross_track_m) for o in on if o.along_track_m >= pc.turn_margin_m) < 1.0
    cancelled = SequencePlanner([frame.make_leg(0, 20.0, 1, -15.0, 115.0)], cancel=True)
    outs = run(SurveyGuidance(cancelled, NoMap(), planner_cfg=pc, vehicle_cfg=RECT), RECT)  # type: ignore[arg-type]
    assert outs[-1].phase == "done" and not any(o.phase == "leg" for o in outs) and len(outs) <= 2


def test_track_errors_and_los_on_a_polyline_leg() -> None:
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    # Northbound, v = east: 20 m up to north 30, then rising 0.1 m per m to 27 at north 100.
    u = np.array([-15.0, 30.0, 100.0, 115.0])
    v = np.array([20.0, 20.0, 27.0, 27.0])
    leg = frame.make_polyline_leg(0, u, v, 1, 23.0)
    assert not leg.straight
    for north in (-10.0, 10.0, 30.0, 60.0, 99.0, 110.0):
        east = float(np.interp(north, u, v))
        along, cross = track_errors(east, north, leg)
        assert cross == pytest.approx(0.0, abs=0.05)
        assert along == pytest.approx(north + 15.0, abs=0.5)
        # On the path the command is the path's direction over the lookahead.
        ahead = float(np.interp(north + 8.0, u, v))
        expect = math.pi / 2 - math.atan2(ahead - east, 8.0)
        assert los_yaw(east, north, leg, 8.0) == pytest.approx(expect, abs=0.01)
    # 2 m east of the path (right of a northbound leg): cross-track -2, steer back to the left.
    on_path = float(np.interp(60.0, u, v))
    along, cross = track_errors(on_path + 2.0, 60.0, leg)
    assert cross == pytest.approx(-2.0, abs=0.05)
    assert los_yaw(on_path + 2.0, 60.0, leg, 8.0) > los_yaw(on_path, 60.0, leg, 8.0)
    # Before the start and past the end the path continues along its end segments (north here).
    assert track_errors(20.0, -30.0, leg)[1] == pytest.approx(0.0, abs=1e-9)
    assert los_yaw(20.0, -30.0, leg, 8.0) == pytest.approx(math.pi / 2)
    assert los_yaw(27.0, 125.0, leg, 8.0) == pytest.approx(math.pi / 2)
    # The command changes smoothly through a vertex (no jump at north 30).
    yaws = [los_yaw(float(np.interp(n, u, v)), n, leg, 8.0) for n in np.arange(15.0, 45.0, 0.25)]
    assert np.max(np.abs(np.diff(yaws))) < math.radians(0.5)


def test_a_polyline_leg_is_followed_and_recorded_like_a_straight_one() -> None:
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    # A kink from slope +0.1 to -0.1 in the middle of the workspace: the largest turn a leg can ask for.
    u = np.array([-15.0, 0.0, 50.0, 100.0, 115.0])
    v = np.array([20.0, 20.0, 25.0, 20.0, 20.0])
    leg = frame.make_polyline_leg(0, u, v, 1, 22.5)
    planner = SequencePlanner([leg])
    pc = PlannerConfig(surface_every_tracks=0)
    outs = run(SurveyGuidance(planner, NoMap(), planner_cfg=pc, vehicle_cfg=RECT), RECT)  # type: ignore[arg-type]
    on = [o for o in outs if o.phase == "leg"]
    assert outs[-1].phase == "done" and on
    inside = [o for o in on if o.along_track_m >= pc.turn_margin_m]
    assert all(o.recording for o in inside)  # no dropout through the vertex
    assert max(abs(o.cross_track_m) for o in inside) < 1.0
    assert sum(o.pass_ended for o in outs) == 1


@pytest.mark.parametrize("jump_m", [2.0, -3.0, 6.0])
def test_an_estimate_jump_on_the_leg_is_flown_out_without_stopping_the_sonar(jump_m: float) -> None:
    # Mid-leg, a global update moves the estimate across track by a few metres (an acoustic range does, every
    # TDMA cycle): line of sight alone would ask for a turn of 14-37 degrees, beyond the heading tolerance.
    frame = TrackFrame(RECT.polygon, 0.0, -10.0, -10.0)
    leg = frame.make_polyline_leg(0, np.array([-15.0, 115.0]), np.array([20.0, 20.0]), 1, 20.0)
    pc = PlannerConfig(surface_every_tracks=0)
    t_jump = 60.0
    guidance = SurveyGuidance(SequencePlanner([leg]), NoMap(), planner_cfg=pc, vehicle_cfg=RECT)  # type: ignore[arg-type]
    outs = run(guidance, RECT, estimate_offset=lambda t: (jump_m if t >= t_jump else 0.0, 0.0))
    assert math.degrees(math.atan2(abs(jump_m), pc.lookahead_m)) > 10.0  # what plain LOS would ask
    on = [o for o in outs if o.phase == "leg"]
    assert outs[-1].phase == "done" and any(o.t_s >= t_jump for o in on)
    after = [o for o in on if o.t_s >= t_jump]
    assert all(o.recording for o in after)  # one pass, no hole at the jump
    assert sum(o.pass_ended for o in outs) == 1
    # The correction is flown out: back on the (estimated) line within 60 m of the jump (10 degrees closes
    # 6 m in 34 m).
    settled = [o for o in after if o.along_track_m >= after[0].along_track_m + 60.0]
    assert settled and max(abs(o.cross_track_m) for o in settled) < 0.5


def test_run_in_is_clean_when_the_next_start_lies_behind_the_vehicle() -> None:
    # A rotated pentagon: successive legs start at very different along-track positions, so the vehicle
    # often reaches the next approach point heading against the leg and must circle it first.
    vehicle = VehicleConfig(workspace="50,-60:200,-40:250,-200:100,-250:40,-150")
    pc = PlannerConfig(track_heading_deg=30.0, surface_every_tracks=0)
    planner = LawnmowerPlanner(
        "zero-error", model=MODEL, planner_cfg=pc, vehicle_cfg=vehicle, coverage_cfg=CoverageConfig()
    )
    outs = run(SurveyGuidance(planner, NoMap(), planner_cfg=pc, vehicle_cfg=vehicle), vehicle, t_max_s=6000.0)
    assert outs[-1].phase == "done"
    for leg in planner.planned_tracks():
        on = [o for o in outs if o.leg_index == leg.index and o.phase == "leg"]
        # Settled well before the workspace edge (the turn margin past the leg start).
        assert all(o.recording for o in on if o.along_track_m >= 0.5 * pc.turn_margin_m)
        assert max(abs(o.cross_track_m) for o in on if o.along_track_m >= pc.turn_margin_m) < 1.0
