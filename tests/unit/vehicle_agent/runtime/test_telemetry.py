"""The shoreside telemetry builders, on cores of a two-vehicle team run in process."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from fleet.config import load_config
from fleet.wire.codec import decode, encode
from simulation.runner import FleetRun
from tests.conftest import REPO
from vehicle_agent.runtime import telemetry


@pytest.fixture(scope="module")
def team() -> Iterator[tuple[FleetRun, list[tuple[float, bool | None, bool]]]]:
    """Two vehicles, no loss, 520 mission seconds; per keyframe of auv1: (t, Status.recording, guidance's)."""
    cfg = load_config(
        REPO / "configs" / "two_vehicles.toml", ['channel.loss_model="none"', "mission.max_duration_s=700"]
    )
    fleet = FleetRun(cfg)
    seen: list[tuple[float, bool | None, bool]] = []
    while fleet.t_s < 520.0:  # through the first turn (about 456 s to 491 s)
        fleet.step()
        core = fleet.by_name["auv1"].core
        out = core.last_output
        assert out is not None
        seen.append((core.t_s, telemetry.status(core).recording, out.recording))
    yield fleet, seen


def test_map_image_carries_both_layers_in_the_image_layout(team: tuple[FleetRun, list]) -> None:
    core = team[0].by_name["auv1"].core
    m = telemetry.map_image(core)
    cmap = core.coverage
    nx, ny = cmap.workspace.shape
    assert m.image.shape == m.mean_image.shape == (ny, nx)
    assert m.image.dtype == m.mean_image.dtype == np.uint8
    p = np.asarray(cmap.prob_covered_grid, dtype=np.float64).T
    mean = np.asarray(cmap.mean_confidence_grid, dtype=np.float64).T
    assert np.abs(m.image / 255.0 - p).max() <= 0.5 / 255 + 1e-6
    assert np.abs(m.mean_image / 255.0 * 0.5 + 0.5 - mean).max() <= 0.25 / 255 + 1e-6
    assert not np.array_equal(m.image, m.mean_image), "the two layers are different functions of a cell"
    assert m.mean_confidence == pytest.approx(cmap.metrics().mean_confidence)
    assert decode(encode(m)) == m


def test_pose_graph_has_teammate_odometry_between_its_poses(team: tuple[FleetRun, list]) -> None:
    core = team[0].by_name["auv1"].core
    g = telemetry.pose_graph(core)
    assert len(g.teammate_poses) >= 2 and set(g.teammates) == {"auv2"}
    assert len(g.odometry) >= 1 and len(g.odometry) == len(g.odometry_teammates)
    poses = {(n, float(r[0])) for n, r in zip(g.teammates, g.teammate_poses, strict=True)}
    times = sorted(t for _, t in poses)
    for mate, (t_a, t_b) in zip(g.odometry_teammates, g.odometry, strict=True):
        assert (mate, t_a) in poses and (mate, t_b) in poses
        assert t_a < t_b and not any(t_a < t < t_b for t in times), "a factor joins consecutive poses"
    assert decode(encode(g)) == g


def test_range_fates_tell_whose_transmission_gave_the_range(team: tuple[FleetRun, list]) -> None:
    core = team[0].by_name["auv1"].core
    g = telemetry.pose_graph(core)
    assert len(g.range_fates) == len(g.ranges) > 0
    assert core.coop is not None
    sched = core.coop.schedule
    for fate, row in zip(g.range_fates, g.ranges, strict=True):
        slot = sched.slot_at(float(row[1]))
        assert slot is not None, "a range is taken at a transmission's start"
        assert fate == ("acknowledged" if sched.owner(slot) == "auv1" else "delivered")
    assert {"delivered", "acknowledged"} <= set(g.range_fates)


def test_pose_graph_thins_the_window_keeping_its_ends(team: tuple[FleetRun, list]) -> None:
    core = team[0].by_name["auv1"].core
    full = telemetry.pose_graph(core)
    thin = telemetry.pose_graph(core, max_poses=3)
    assert len(thin.times_s) <= 3 < len(full.times_s)
    assert thin.times_s[0] == full.times_s[0] and thin.times_s[-1] == full.times_s[-1]
    assert thin.t_sw_s == full.t_sw_s


def test_a_vehicle_alone_has_no_teammate_graph() -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml", ["channel.comms=false"])
    fleet = FleetRun(cfg)
    for _ in range(5):
        fleet.step()
    g = telemetry.pose_graph(fleet.by_name["auv1"].core)
    assert len(g.teammate_poses) == len(g.odometry) == len(g.ranges) == len(g.range_fates) == 0
    assert len(g.times_s) >= 1


def test_plan_splits_into_the_cores_legs(team: tuple[FleetRun, list]) -> None:
    core = team[0].by_name["auv1"].core
    p = telemetry.plan(core)
    legs = core.planned_polylines()
    assert len(p.leg_starts) == len(legs) > 1
    bounds = [*p.leg_starts.tolist(), len(p.waypoints)]
    for i, leg in enumerate(legs):
        assert np.allclose(p.waypoints[bounds[i] : bounds[i + 1]], np.array(leg, dtype=np.float64))
    assert core.last_output is not None and p.track_index == core.last_output.leg_index
    assert decode(encode(p)) == p


def test_status_says_when_the_sonar_records(team: tuple[FleetRun, list]) -> None:
    seen = team[1]
    assert all(sent == guided for _, sent, guided in seen)
    assert {True, False} <= {sent for _, sent, _ in seen}, "the survey records on legs and not in turns"
    core = team[0].by_name["auv1"].core
    s = telemetry.status(core, acomms_sent=7, acomms_received=3, router_connected=False)
    assert (s.acomms_sent, s.acomms_received, s.router_connected) == (7, 3, False)
    assert s.covered_fraction == pytest.approx(core.coverage.metrics().fraction_covered)
    assert telemetry.status(core, done=True).recording is False
    assert decode(encode(s)) == s
