"""The dashboard's pure state model: newest wins, exact counters, bounded histories, fault log."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from fleet.keys import FleetKeys
from fleet.wire.messages import FaultsApplied, FaultSpec, LossSpec, MapImage, PacketEvent, Status, Truth
from shoreside.scenarios import set_command
from shoreside.state import FleetState, History
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.workspace import Workspace

KEYS = FleetKeys("t")


def state(**kw: object) -> FleetState:
    return FleetState(keys=KEYS, vehicles=("a", "b"), time_scale=10.0, **kw)  # type: ignore[arg-type]


def map_msg(v: str, t: float, frac: float) -> MapImage:
    return MapImage(vehicle=v, t_s=t, origin_east_m=0.0, origin_north_m=0.0, cell_m=1.0,
                    image=np.full((4, 5), int(255 * frac), np.uint8), covered_fraction=frac)


def event(kind: str, fate: str, pid: int, sender: str = "a", receiver: str | None = "b", reason: str | None = None,
          t: float = 10.0) -> PacketEvent:
    return PacketEvent(kind=kind, packet_id=pid, sender=sender, receiver=receiver, fate=fate, reason=reason,  # type: ignore[arg-type]
                       send_time_s=t, due_time_s=t + 2.0 if kind == "rx" else None, published_s=t + 2.0,
                       rate=1, n_bytes=120, airtime_s=1.5)


def test_newest_map_wins_and_an_older_copy_is_ignored() -> None:
    s = state()
    s.ingest(map_msg("a", 20.0, 0.2), 0.0)
    s.ingest(map_msg("a", 10.0, 0.1), 0.1)  # a late catch-up reply
    assert s.vehicles["a"].map is not None and s.vehicles["a"].map.t_s == 20.0
    assert s.vehicles["a"].versions["map"] == 1
    s.ingest(map_msg("a", 30.0, 0.3), 0.2)
    assert s.vehicles["a"].versions["map"] == 2
    assert s.vehicles["a"].coverage.values == [0.2, 0.3]


def test_packet_fates_are_counted_exactly_per_link_with_drop_reasons() -> None:
    s = state()
    s.ingest(Status(vehicle="b", t_s=1.0, mode="leg", east_m=100.0, north_m=0.0, heading_rad=0.0), 0.0)
    s.ingest(Status(vehicle="a", t_s=1.0, mode="leg", east_m=0.0, north_m=0.0, heading_rad=0.0), 0.0)
    fates = ["delivered", "dropped", "delivered", "range_only", "dropped", "partial"]
    for i, f in enumerate(fates):
        s.ingest(event("tx", "accepted", i), 0.0)
        s.ingest(event("rx", f, i, reason="sync_loss" if f == "dropped" else None), 0.0)
    link = s.links[("a", "b")]
    assert link.delivered == 2 and link.dropped == 2 and link.total == len(fates)
    assert link.drop_reasons["sync_loss"] == 2
    assert s.senders["a"].accepted == len(fates) and s.senders["a"].max_bytes == 120
    assert s.delivered_total() == 4
    assert sum("dropped: sync_loss" in text for _, text in s.events) == 2
    assert s.rings and s.rings[-1].max_radius_m > 100.0  # reaches the farthest teammate


def test_rings_grow_and_expire() -> None:
    s = state()
    s.ingest(Status(vehicle="a", t_s=1.0, mode="leg", east_m=0.0, north_m=0.0, heading_rad=0.0), 0.0)
    s.ingest(Status(vehicle="b", t_s=1.0, mode="leg", east_m=300.0, north_m=0.0, heading_rad=0.0), 0.0)
    s.ingest(event("tx", "accepted", 1), 100.0)
    ring = s.rings[0]
    r1, r2 = s.ring_radius_m(ring, 100.5), s.ring_radius_m(ring, 101.0)
    assert 0.0 < r1 < r2 <= ring.max_radius_m
    s.expire(200.0)
    assert not s.rings


def test_faults_log_request_and_the_emulators_answer() -> None:
    s = state()
    cmd = set_command(link=None, loss_model="bernoulli", loss_probability=1.0)
    s.requested(cmd)
    spec = FaultSpec(link=None, both_ways=True, loss=LossSpec(kind="bernoulli", params=(("p", 1.0),)), rate=None,
                     blackout=None, range_limit_m=None)
    s.ingest(FaultsApplied(request_id=cmd.request_id, ok=True, error=None, applied_at_s=50.0, active=(spec,)), 0.0)
    texts = [t for _, t in s.events]
    assert any(t.startswith(f"requested {cmd.request_id}") for t in texts)
    assert any("emulator applied" in t and "bernoulli (p=1)" in t for t in texts)
    assert s.faults is not None and s.faults.active == (spec,)
    s.ingest(FaultsApplied(request_id="x", ok=False, error="bad link", applied_at_s=51.0, active=(spec,)), 0.0)
    assert "refused x" in s.events[-1][1]


def test_liveliness_marks_vehicles_alive_and_gone() -> None:
    s = state()
    s.on_alive(KEYS.alive("agent", "a"), True)
    s.on_alive(KEYS.alive("emulator", "emulator"), True)
    assert s.vehicles["a"].alive and s.alive["emulator"] == {"emulator"}
    s.on_alive(KEYS.alive("agent", "a"), False)
    assert not s.vehicles["a"].alive
    s.on_alive("other/fleet/alive/agent/z", True)  # another fleet's key is ignored
    assert "z" not in s.vehicles


def test_mission_summary_when_every_vehicle_is_done() -> None:
    s = state()
    for v in ("a", "b"):
        assert not s.mission_done
        s.ingest(Status(vehicle=v, t_s=500.0, mode="done", east_m=0.0, north_m=0.0, heading_rad=0.0,
                        covered_fraction=0.99, path_length_m=1000.0, done=True), 0.0)
    assert s.mission_done and s.summary is not None
    assert s.summary["vehicles"]["a"]["covered_fraction"] == 0.99


def test_truth_track_and_truth_map_inside_the_workspace() -> None:
    ws = Workspace.from_polygon([(0, 0), (100, 0), (100, 100), (0, 100)], 1.0)
    curve = SensorCurve.parametric(nadir_confidence=0.8, plateau_confidence=0.99, plateau_start_m=2.0,
                                   plateau_end_m=20.0, fade_end_m=30.0)
    s = FleetState(keys=KEYS, vehicles=("a",), workspaces={"a": ws}, curve=curve, w_th=0.95)
    for i in range(30):
        s.ingest(Truth(vehicle="a", t_s=float(i), east_m=50.0, north_m=5.0 + 3.0 * i, depth_m=5.0,
                       heading_rad=np.pi / 2), 0.0)
    v = s.vehicles["a"]
    assert v.truth_map is not None and 0.2 < v.truth_map.fraction_covered() < 0.6
    assert len(v.true_track) >= 10
    assert s.mission_time_s == 29.0


def test_mission_time_is_carried_on_at_the_time_scale_for_a_few_seconds() -> None:
    s = state()
    s.ingest(map_msg("a", 100.0, 0.1), 1000.0)
    assert s.now_s(1001.0) == 110.0
    assert s.now_s(1100.0) == 150.0  # at most 5 wall s ahead of the last report


@given(st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=3000), st.integers(4, 64))
def test_history_stays_bounded_and_in_time_order(ts: list[float], cap: int) -> None:
    h = History(cap)
    for t in ts:
        h.add(t, t)
    assert len(h) <= cap
    assert all(a < b for a, b in zip(h.t_s, h.t_s[1:], strict=False))


def test_surfacing_is_logged_once_per_surfacing() -> None:
    s = state()
    for t, mode in enumerate(["leg", "surfacing", "surfacing", "leg", "surfacing"]):
        s.ingest(Status(vehicle="a", t_s=float(t), mode=mode, east_m=1.0, north_m=2.0, heading_rad=0.0), 0.0)
    assert len(s.vehicles["a"].surfacings) == 2
    assert sum("surfaced" in text for _, text in s.events) == 2


def _truth_state() -> tuple[FleetState, Workspace]:
    ws = Workspace.from_polygon([(0, 0), (100, 0), (100, 100), (0, 100)], 1.0)
    curve = SensorCurve.parametric(nadir_confidence=0.8, plateau_confidence=0.99, plateau_start_m=2.0,
                                   plateau_end_m=20.0, fade_end_m=30.0)
    return FleetState(keys=KEYS, vehicles=("a",), workspaces={"a": ws}, curve=curve, w_th=0.95), ws


def _status(t: float, recording: bool | None) -> Status:
    return Status(vehicle="a", t_s=t, mode="leg", east_m=50.0, north_m=0.0, heading_rad=0.0, recording=recording)


def _north_pass(s: FleetState, t0: int, n: int, east_m: float = 50.0, north0_m: float = 5.0) -> None:
    for i in range(t0, t0 + n):
        s.ingest(Truth(vehicle="a", t_s=float(i), east_m=east_m, north_m=north0_m + 3.0 * (i - t0), depth_m=5.0,
                       heading_rad=np.pi / 2), 0.0)


def test_truth_map_credits_only_what_the_status_says_was_recorded() -> None:
    s, _ = _truth_state()
    v = s.vehicles["a"]
    s.ingest(_status(0.0, False), 0.0)
    _north_pass(s, 1, 30)  # inside the workspace, but the sonar is off
    s.ingest(_status(40.0, False), 0.0)
    assert v.truth_map is not None and v.truth_map.fraction_covered() == 0.0
    assert not v.pending_truth
    s.ingest(_status(41.0, True), 0.0)
    _north_pass(s, 42, 30, east_m=20.0)
    assert v.truth_map.fraction_covered() == 0.0, "segments wait for a status at or after their end"
    assert len(v.pending_truth) == 30  # with the jump from the previous pass
    s.ingest(_status(80.0, True), 0.0)
    assert not v.pending_truth and 0.2 < v.truth_map.fraction_covered() < 0.6


def test_truth_map_credits_a_recorded_swath_outside_the_workspace_and_not_across_a_change() -> None:
    s, _ = _truth_state()
    v = s.vehicles["a"]
    s.ingest(_status(0.0, True), 0.0)
    _north_pass(s, 1, 30, east_m=-10.0)  # the track outside, its swath reaching in: recorded
    s.ingest(_status(31.0, True), 0.0)
    assert v.truth_map is not None
    outside = v.truth_map.fraction_covered()
    assert outside > 0.05
    s.ingest(_status(32.0, False), 0.0)
    _north_pass(s, 33, 30, east_m=80.0)
    s.ingest(_status(63.0, True), 0.0)  # recording again at the end, but not at the start: not credited
    assert v.truth_map.fraction_covered() == outside


def test_truth_map_without_a_recording_flag_uses_the_workspace() -> None:
    s, _ = _truth_state()
    s.ingest(_status(0.0, None), 0.0)
    _north_pass(s, 1, 30)
    v = s.vehicles["a"]
    assert v.truth_map is not None and 0.2 < v.truth_map.fraction_covered() < 0.6 and not v.pending_truth
