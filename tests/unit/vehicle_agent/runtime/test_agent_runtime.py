"""The agent, its sim driver and the fleet simulator over the in-memory bus (no sockets)."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest

from fleet.clock import ScaledClock
from fleet.config import load_config
from fleet.errors import FleetError, RejectedInput
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import decode, encode
from fleet.wire.messages import FrameBatch, Setpoint, SimFrame, Status, Truth
from simulation.sim_process import FleetSimulator
from tests.conftest import REPO
from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.drivers.sim import SimDriver, frame_to_message

KEYS = FleetKeys("unit")
CFG = load_config(
    REPO / "configs" / "single_auv.toml",
    ['vehicles.auv1.workspace="50,-60:110,-60:110,-120:50,-120"', "planner.turn_margin_m=15.0",
     "mission.max_duration_s=120.0"],
)


def _frame(k: int) -> SimFrame:
    f = SensorFrame(t_s=float(k), dt_s=1.0, dvl_body_mps=(1.0, 0.0), compass_heading_rad=3.14, depth_m=0.0, gps=None)
    return frame_to_message("auv1", k, f)


def test_sim_driver_hands_on_every_frame_once_in_order_filling_gaps_from_the_history() -> None:
    bus = InMemoryBus()
    sim_side, agent_side = bus.transport("sim"), bus.transport("agent")
    history = {k: _frame(k) for k in range(1, 8)}

    def reply(selector: str) -> list[tuple[str, bytes]]:
        parsed = KEYS.parse_history_index(selector)
        assert parsed is not None
        first = parsed[1]
        frames = tuple(history[k] for k in sorted(history) if k >= first)
        return [(selector, encode(FrameBatch(vehicle="auv1", first_index=first, frames=frames, latest_index=7)))]

    sim_side.declare_queryable(KEYS.sim_history_expr("auv1"), reply)
    drv = SimDriver("auv1", CFG, agent_side, KEYS)
    drv.start()
    for k in (1, 2, 2, 5, 4):  # a duplicate, and 3 missing: taken from the history
        sim_side.publish(KEYS.sim_frames("auv1"), encode(history[k]), reliable=True)
    got = drv.poll(0.0)
    assert [f.t_s for f in got.frames] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    assert got.link_up
    stats = drv.stats()
    assert stats["history_queries"] >= 1 and stats["duplicate"] >= 1 and stats["frames"] == 7
    sim_side.publish(KEYS.sim_frames("auv1"), encode(history[7]), reliable=True)
    assert drv.poll(0.0).frames == []  # already handed on


def test_sim_driver_says_once_when_the_history_has_rolled_past_the_frame_it_needs(caplog) -> None:
    bus = InMemoryBus()
    sim_side, agent_side = bus.transport("sim"), bus.transport("agent")
    history = {k: _frame(k) for k in range(20, 31)}  # keyframes 1..19 fell off the bounded history

    def reply(selector: str) -> list[tuple[str, bytes]]:
        first = KEYS.parse_history_index(selector)[1]
        frames = tuple(history[k] for k in sorted(history) if k >= first)
        return [(selector, encode(FrameBatch(vehicle="auv1", first_index=first, frames=frames, latest_index=30)))]

    sim_side.declare_queryable(KEYS.sim_history_expr("auv1"), reply)
    drv = SimDriver("auv1", CFG, agent_side, KEYS, history_retry_s=0.0)
    drv.start()
    with caplog.at_level("ERROR"):
        for k in (25, 26):
            sim_side.publish(KEYS.sim_frames("auv1"), encode(history[k]), reliable=True)
            assert drv.poll(0.0).frames == []  # nothing handed on out of order
    assert drv.stats()["history_lost"] == 2 and drv.stats()["next_index"] == 1
    said = [r.getMessage() for r in caplog.records if "history starts at 20" in r.getMessage()]
    assert len(said) == 1 and "needs keyframe 1" in said[0]


def _warm_agent() -> None:
    """Build one agent core first, so the imports it loads (GTSAM among them) are not timed by a scaled clock."""
    from vehicle_agent.runtime.agent_process import VehicleAgent

    bus = InMemoryBus()
    FleetSimulator(CFG, bus.transport("sim"), KEYS, ScaledClock(1.0)).start()
    t = bus.transport("agent")
    with VehicleAgent("auv1", CFG, t, SimDriver("auv1", CFG, t, KEYS), KEYS) as agent:
        assert agent._build_core(threading.Event())


def test_sim_driver_counts_garbage_and_raises_it_when_strict() -> None:
    bus = InMemoryBus()
    pub = bus.transport("x")
    lax = SimDriver("auv1", CFG, bus.transport("agent"), KEYS, rejections=RejectionCounter("t", strict=False))
    lax.start()
    for payload in (b"", b"\x00\x01", encode(Truth(vehicle="auv1", t_s=0, east_m=0, north_m=0, depth_m=0))):
        pub.publish(KEYS.sim_frames("auv1"), payload, reliable=True)
    pub.publish(KEYS.sim_frames("auv1"), encode(frame_to_message("auv2", 1, SensorFrame(
        t_s=1.0, dt_s=1.0, dvl_body_mps=(1.0, 0.0), compass_heading_rad=0.0, depth_m=0.0, gps=None))), reliable=True)
    assert lax.poll(0.0).frames == []
    assert sum(lax.stats()["rejected"].values()) == 4
    strict = SimDriver("auv1", CFG, bus.transport("agent2"), KEYS, rejections=RejectionCounter("t", strict=True))
    strict.start()
    pub.publish(KEYS.sim_frames("auv1"), b"\xff", reliable=True)
    with pytest.raises(RejectedInput):
        strict.poll(0.0)


@pytest.mark.timeout(120)
def test_agent_surveys_against_the_simulator_and_serves_its_latest_state() -> None:
    from vehicle_agent.runtime.agent_process import VehicleAgent

    _warm_agent()  # at 400x the history (mission + 16 s) lasts 0.34 s: the agent must join well within it
    bus = InMemoryBus()
    clock = ScaledClock(400.0)
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, clock)
    stop = threading.Event()
    sim.start()
    # An agent behind the 400x clock finishes after the simulator's time limit: wait for it, bounded.
    runner = threading.Thread(target=sim.run, args=(stop,), kwargs={"finish_wait_s": 60.0}, daemon=True)
    runner.start()
    try:
        while sim.vehicles["auv1"].index < 10:  # stepped before its agent is up: the history fills the gap
            time.sleep(0.005)
        t = bus.transport("agent")
        drv = SimDriver("auv1", CFG, t, KEYS)
        agent = VehicleAgent("auv1", CFG, t, drv, KEYS)
        with agent:
            assert agent.run(stop) is True
            replies = bus.transport("dash").get(KEYS.state("auv1", "status"))
            status = decode(replies[0][1], Status)
            assert status.done and status.vehicle == "auv1"
            assert bus.transport("dash").get(KEYS.state("auv1", "map"))
        runner.join(timeout=70)
        assert not runner.is_alive()
    finally:
        stop.set()
        sim.close()
    res = agent.result()
    assert res["finished"]
    frames = res["runtime"]["counts"]["frames"]
    assert frames == res["summary"]["duration_s"] >= 120
    assert res["driver_stats"].get("history_frames", 0) >= 5, res["driver_stats"]
    v = sim.summary()["vehicles"]["auv1"]
    assert v["finished_index"] == frames
    assert v["stats"]["held_no_guidance"] >= 5  # waited at the surface for its agent


def test_agent_counts_bad_arrivals() -> None:
    from vehicle_agent.runtime.agent_process import VehicleAgent

    bus = InMemoryBus()
    FleetSimulator(CFG, bus.transport("sim"), KEYS, ScaledClock(1.0)).start()  # answers with the start heading
    t = bus.transport("agent")
    agent = VehicleAgent("auv1", CFG, t, SimDriver("auv1", CFG, t, KEYS), KEYS, strict=False)
    assert agent._build_core(threading.Event())
    with agent:
        pub = bus.transport("forger")
        pub.publish(KEYS.acoustic_rx("auv1"), b"garbage", reliable=True)
        pub.publish(KEYS.acoustic_rx("auv1"), encode(Truth(vehicle="a", t_s=0, east_m=0, north_m=0, depth_m=0)),
                    reliable=True)
        agent._drain_rx()
    assert agent.rejections.as_dict() == {"malformed": 1, "unexpected_message": 1}


# ------------------------------------------------------------------------------------------------
# The distributed loop against the in-process runner: the simulator stepped by hand, keyframe by keyframe.

SURVEY = load_config(
    REPO / "configs" / "single_auv.toml",
    ['vehicles.auv1.workspace="50,-60:90,-60:90,-100:50,-100"', "planner.turn_margin_m=10.0"],
)


class _Setpoints:
    """The newest setpoint the agent published (the bus delivers on the publishing thread)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.t_s = -1.0
        self.finished = False

    def on_guidance(self, key: str, payload: bytes) -> None:
        g = decode(payload, Setpoint)
        with self.cond:
            self.t_s = max(self.t_s, g.t_s)
            self.finished = self.finished or g.finished
            self.cond.notify_all()

    def wait_for(self, t_s: float, timeout_s: float = 30.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.finished or self.t_s >= t_s - 1e-9, timeout_s)


class _HeldFrames:
    """The simulator's transport, with one vehicle's keyframes held back while ``holding`` (then released in
    order); everything else passes straight through."""

    def __init__(self, transport: Any, key: str) -> None:
        self._t, self._key = transport, key
        self.holding = False
        self._held: list[tuple[str, bytes, bool]] = []

    def publish(self, key: str, payload: bytes, reliable: bool) -> None:
        if self.holding and key == self._key:
            self._held.append((key, payload, reliable))
        else:
            self._t.publish(key, payload, reliable)

    def release(self) -> None:
        held, self._held = self._held, []
        for key, payload, reliable in held:
            self._t.publish(key, payload, reliable)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._t, name)


def _survey_by_hand(late_keyframes: set[int]) -> tuple[dict, dict, FleetSimulator]:
    """Agent (own thread) and simulator over the in-memory bus; the simulator steps keyframe ``k`` once the
    setpoint for it is in, except for the keyframes in ``late_keyframes``, stepped without waiting: the
    frame before each of those is held back from the agent until that keyframe is stepped, so its setpoint
    is late however fast the agent answers."""
    from vehicle_agent.runtime.agent_process import VehicleAgent

    bus = InMemoryBus()
    frames = _HeldFrames(bus.transport("sim"), KEYS.sim_frames("auv1"))
    sim = FleetSimulator(SURVEY, frames, KEYS, ScaledClock(1.0))
    setpoints = _Setpoints()
    bus.transport("probe").subscribe(KEYS.setpoint("auv1"), setpoints.on_guidance)
    t = bus.transport("agent")
    agent = VehicleAgent("auv1", SURVEY, t, SimDriver("auv1", SURVEY, t, KEYS), KEYS)
    stop = threading.Event()
    box: dict[str, bool] = {}
    sim.start()
    with agent:
        runner = threading.Thread(target=lambda: box.setdefault("done", agent.run(stop, poll_s=0.01)), daemon=True)
        runner.start()
        try:
            dt = SURVEY.estimator.keyframe_s
            for k in range(1, 5000):
                if k not in late_keyframes:
                    assert setpoints.wait_for((k - 1) * dt), f"no setpoint for keyframe {k}"
                frames.holding = (k + 1) in late_keyframes
                sim.step(k)
                if not frames.holding:
                    frames.release()
                if sim.all_finished:
                    break
            frames.holding = False
            frames.release()
            runner.join(timeout=60)
            assert not runner.is_alive()
        finally:
            stop.set()
            sim.close()
    assert box.get("done") is True
    return agent.result(), sim.summary()["vehicles"]["auv1"], sim


def _in_process() -> dict:
    from simulation.runner import FleetRun

    fleet = FleetRun(SURVEY)
    while not fleet.done:
        fleet.step()
    r = fleet.runs[0]
    return {"summary": r.core.summary(), "path": r.core.est_path_m, "truth": r.truth.fraction_covered(),
            "legs": r.core.guidance.legs_completed, "track": r.core.est_track}


@pytest.mark.timeout(240)
def test_on_time_setpoints_make_the_distributed_survey_the_in_process_one() -> None:
    ref = _in_process()
    res, sim_v, _ = _survey_by_hand(late_keyframes=set())
    assert sim_v["stats"].get("late_guidance", 0) == 0 and sim_v["stats"].get("held_no_guidance", 0) == 0
    s = res["summary"]
    assert s["duration_s"] == ref["summary"]["duration_s"]
    assert s["complete"] == ref["summary"]["complete"] is True
    assert s["gps_fixes"] == ref["summary"]["gps_fixes"]
    assert res["est_path_m"] == pytest.approx(ref["path"], abs=1e-9)
    assert np.array_equal(np.array(res["est_track"]), np.array(ref["track"]))
    assert sim_v["truth"]["fraction_covered"] == pytest.approx(ref["truth"], abs=1e-12)
    assert sim_v["finished_index"] == res["runtime"]["counts"]["frames"]
    timing = res["runtime"]["timing_ms"]
    assert timing["response"]["count"] == res["runtime"]["counts"]["frames"]
    assert sim_v["stats"]["timing_ms"]["response"]["count"] >= res["runtime"]["counts"]["frames"] - 1


@pytest.mark.timeout(240)
def test_late_setpoints_are_held_and_the_survey_still_flies_every_leg_and_ends_as_in_process() -> None:
    ref = _in_process()
    # Late by one keyframe every 17 keyframes, and by up to five in a row (a long global update) twice.
    late = set(range(17, 500, 17)) | set(range(120, 125)) | set(range(300, 305))
    res, sim_v, _ = _survey_by_hand(late_keyframes=late)
    stats = sim_v["stats"]
    # Every keyframe stepped without its setpoint was flown on the one before, and counted.
    assert stats["late_guidance"] == sum(1 for k in late if k <= sim_v["finished_index"])
    assert max(int(n) for n in stats["late_by_keyframes"]) >= 2
    s = res["summary"]
    # Every leg planned was flown, and the survey ends on the same decision as in process.
    assert s["tracks"] == ref["summary"]["tracks"]
    assert s["complete"] == ref["summary"]["complete"] is True
    assert sim_v["truth"]["fraction_covered"] >= min(ref["truth"], SURVEY.coverage.p1)
    assert abs(s["duration_s"] - ref["summary"]["duration_s"]) <= 0.05 * ref["summary"]["duration_s"]
    assert sim_v["finished_index"] == res["runtime"]["counts"]["frames"]


def test_a_setpoint_published_before_the_simulator_listens_is_sent_again() -> None:
    bus = InMemoryBus()
    t = bus.transport("agent")
    drv = SimDriver("auv1", CFG, t, KEYS, resend_s=0.0)
    drv.start()
    from vehicle_agent.guidance import GuidanceOutput

    out = GuidanceOutput(t_s=0.0, yaw_rad=1.0, speed_mps=1.0, surface=False, recording=False, phase="transit",
                         leg_index=0, pass_ended=False, along_track_m=0.0, cross_track_m=0.0)
    drv.command(out)  # nobody listens yet: lost
    got: list[Setpoint] = []
    bus.transport("sim").subscribe(KEYS.setpoint("auv1"), lambda k, p: got.append(decode(p, Setpoint)))
    drv.poll(0.0)  # no frame yet: the latest setpoint goes out again
    assert [g.seq for g in got] == [1] and got[0].yaw_rad == 1.0
    assert drv.stats()["guidance_resent"] == 1
    sim_side = bus.transport("simpub")
    sim_side.publish(KEYS.sim_frames("auv1"), encode(_frame(1)), reliable=True)
    assert drv.poll(0.0).frames
    drv.poll(0.0)  # frames are coming: nothing is sent again
    assert len(got) == 1


def test_the_agent_starts_from_the_simulated_compass_and_waits_for_it() -> None:
    bus = InMemoryBus()
    t = bus.transport("agent")
    drv = SimDriver("auv1", CFG, t, KEYS)
    with pytest.raises(FleetError):
        drv.wait_ready(0.0)  # no simulator yet
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, ScaledClock(1.0)).start()
    assert drv.wait_ready(0.0) == sim.vehicles["auv1"].sim.compass_heading_rad
