"""The agent, its sim driver and the fleet simulator over the in-memory bus (no sockets)."""

from __future__ import annotations

import threading
import time

import pytest

from fleet import telemetry_codec as tc
from fleet.clock import ScaledClock
from fleet.config import load_config
from fleet.errors import RejectedInput
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.sim_process import FleetSimulator
from fleet.simulator import SensorFrame
from fleet.transport import InMemoryBus
from tests.conftest import REPO
from vehicle_agent.sim_driver import SimDriver, frame_to_message

KEYS = FleetKeys("unit")
CFG = load_config(
    REPO / "configs" / "single_auv.toml",
    ['vehicles.auv1.workspace="50,-60:110,-60:110,-120:50,-120"', "planner.turn_margin_m=15.0",
     "mission.max_duration_s=120.0"],
)


def _frame(k: int) -> tc.SimFrame:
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
        return [(selector, tc.encode(tc.FrameBatch(vehicle="auv1", first_index=first, frames=frames, latest_index=7)))]

    sim_side.declare_queryable(KEYS.sim_history_expr("auv1"), reply)
    drv = SimDriver("auv1", CFG, agent_side, KEYS)
    drv.start()
    for k in (1, 2, 2, 5, 4):  # a duplicate, and 3 missing: taken from the history
        sim_side.publish(KEYS.sim_frames("auv1"), tc.encode(history[k]), reliable=True)
    got = drv.poll(0.0)
    assert [f.t_s for f in got.frames] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    assert got.link_up
    stats = drv.stats()
    assert stats["history_queries"] >= 1 and stats["duplicate"] >= 1 and stats["frames"] == 7
    sim_side.publish(KEYS.sim_frames("auv1"), tc.encode(history[7]), reliable=True)
    assert drv.poll(0.0).frames == []  # already handed on


def test_sim_driver_counts_garbage_and_raises_it_when_strict() -> None:
    bus = InMemoryBus()
    pub = bus.transport("x")
    lax = SimDriver("auv1", CFG, bus.transport("agent"), KEYS, rejections=RejectionCounter("t", strict=False))
    lax.start()
    for payload in (b"", b"\x00\x01", tc.encode(tc.Truth(vehicle="auv1", t_s=0, east_m=0, north_m=0, depth_m=0))):
        pub.publish(KEYS.sim_frames("auv1"), payload, reliable=True)
    pub.publish(KEYS.sim_frames("auv1"), tc.encode(frame_to_message("auv2", 1, SensorFrame(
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
    from fleet.agent_process import VehicleAgent

    bus = InMemoryBus()
    clock = ScaledClock(400.0)
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, clock)
    stop = threading.Event()
    sim.start()
    runner = threading.Thread(target=sim.run, args=(stop,), daemon=True)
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
            status = tc.decode(replies[0][1], tc.Status)
            assert status.done and status.vehicle == "auv1"
            assert bus.transport("dash").get(KEYS.state("auv1", "map"))
        runner.join(timeout=30)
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
    from fleet.agent_process import VehicleAgent

    bus = InMemoryBus()
    t = bus.transport("agent")
    agent = VehicleAgent("auv1", CFG, t, SimDriver("auv1", CFG, t, KEYS), KEYS, strict=False)
    agent._build_core(threading.Event())
    with agent:
        pub = bus.transport("forger")
        pub.publish(KEYS.acoustic_rx("auv1"), b"garbage", reliable=True)
        pub.publish(KEYS.acoustic_rx("auv1"), tc.encode(tc.Truth(vehicle="a", t_s=0, east_m=0, north_m=0, depth_m=0)),
                    reliable=True)
        agent._drain_rx()
    assert agent.rejections.as_dict() == {"malformed": 1, "unexpected_message": 1}
