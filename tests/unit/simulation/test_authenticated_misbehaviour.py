"""Defence in depth: even a process with a valid identity cannot wedge another (in memory, no sockets).

The router's access control already lets only a vehicle's own identity publish its setpoints and status,
and only the simulator's its keyframes. These are the checks behind it, for a process that holds the
right identity and misbehaves (or is corrupted): a setpoint ``seq`` or time far beyond the keyframes
stepped is rejected instead of obeyed for the rest of the mission; a keyframe index beyond the
simulator's latest is rejected after one history query instead of starting one per keyframe; a "done"
that the vehicle's next status contradicts does not end the mission.
"""

from __future__ import annotations

import numpy as np

from channel_emulator.runtime.emulator_process import _DoneWatch
from fleet.clock import SimClock
from fleet.config import load_config
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import encode
from fleet.wire.messages import FrameBatch, Setpoint, Status
from simulation.sim_process import SEQ_SLACK, FleetSimulator
from tests.conftest import REPO
from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.drivers.sim import SimDriver, frame_to_message

KEYS = FleetKeys("unit")
CFG = load_config(REPO / "configs" / "single_auv.toml",
                  ['vehicles.auv1.workspace="50,-60:110,-60:110,-120:50,-120"', "planner.turn_margin_m=15.0"])


def _setpoint(seq: int, t_s: float, yaw: float = 0.0, finished: bool = False) -> bytes:
    return encode(Setpoint(vehicle="auv1", t_s=t_s, seq=seq, yaw_rad=yaw, speed_mps=1.0, surface=False,
                           recording=True, finished=finished))


def test_a_setpoint_seq_far_beyond_the_keyframes_is_rejected_not_obeyed_forever() -> None:
    bus = InMemoryBus()
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, SimClock(), strict=False).start()
    agent = bus.transport("agent")
    agent.publish(KEYS.setpoint("auv1"), _setpoint(1, 0.0, yaw=0.1), reliable=True)
    sim.step(1)
    agent.publish(KEYS.setpoint("auv1"), _setpoint(2**40, 1.0, yaw=3.0), reliable=True)  # the attack
    agent.publish(KEYS.setpoint("auv1"), _setpoint(2, 1.0, yaw=0.2), reliable=True)  # the real agent, next
    sim.step(2)
    assert sim._latest["auv1"].seq == 2 and sim._latest["auv1"].yaw_rad == 0.2
    for k in range(3, 30):  # and it keeps following the real agent
        agent.publish(KEYS.setpoint("auv1"), _setpoint(k, k - 1.0, yaw=0.01 * k), reliable=True)
        sim.step(k)
    assert sim._latest["auv1"].seq == 29
    assert sim.rejections.as_dict() == {"guidance_from_the_future": 1}
    sim.close()


def test_a_setpoint_for_a_keyframe_not_stepped_yet_is_rejected() -> None:
    bus = InMemoryBus()
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, SimClock(), strict=False).start()
    agent = bus.transport("agent")
    agent.publish(KEYS.setpoint("auv1"), _setpoint(1, 1e6, finished=True), reliable=True)  # "finished", far ahead
    agent.publish(KEYS.setpoint("auv1"), _setpoint(SEQ_SLACK + 5, 0.0), reliable=True)  # seq beyond the slack
    sim.step(1)
    assert "auv1" not in sim._latest and sim.vehicles["auv1"].finished_index is None
    assert sim.rejections.as_dict() == {"guidance_from_the_future": 2}
    sim.close()


def _frame(k: int) -> bytes:
    f = SensorFrame(t_s=float(k), dt_s=1.0, dvl_body_mps=(1.0, 0.0), compass_heading_rad=3.14, depth_m=0.0, gps=None)
    return encode(frame_to_message("auv1", k, f))


def test_a_keyframe_index_far_ahead_costs_one_history_query_not_one_per_keyframe() -> None:
    bus = InMemoryBus()
    sim_side, agent_side = bus.transport("sim"), bus.transport("agent")
    latest = {"k": 0}

    def history(selector: str) -> list[tuple[str, bytes]]:  # the simulator's: nothing beyond what it stepped
        parsed = KEYS.parse_history_index(selector)
        assert parsed is not None
        return [(selector, encode(FrameBatch(vehicle="auv1", first_index=parsed[1], frames=(),
                                             latest_index=latest["k"])))]

    sim_side.declare_queryable(KEYS.sim_history_expr("auv1"), history)
    drv = SimDriver("auv1", CFG, agent_side, KEYS, rejections=RejectionCounter("t", strict=False))
    drv.start()
    sim_side.publish(KEYS.sim_frames("auv1"), _frame(9_999_999), reliable=True)  # the attack
    handed = []
    for k in range(1, 200):
        latest["k"] = k
        sim_side.publish(KEYS.sim_frames("auv1"), _frame(k), reliable=True)
        handed += [f.t_s for f in drv.poll(0.0).frames]
    stats = drv.stats()
    assert handed == [float(k) for k in range(1, 200)]  # every real keyframe, once, in order
    assert stats["history_queries"] == 1 and stats["rejected"] == {"frame_beyond_simulator": 1}


def _status(done: bool) -> bytes:
    return encode(Status(vehicle="auv1", t_s=10.0, mode="done" if done else "survey", east_m=0.0, north_m=0.0,
                         heading_rad=0.0, cov_xy_m2=np.eye(2), path_length_m=1.0, covered_fraction=0.5,
                         acomms_sent=0, acomms_received=0, router_connected=True, done=done))


def test_a_done_the_vehicles_next_status_contradicts_does_not_end_the_mission() -> None:
    watch = _DoneWatch(KEYS, ["auv1"])
    key = KEYS.telemetry("auv1", "status")
    watch.on_join(KEYS.alive("agent", "auv1"))
    watch.on_status(key, _status(True))  # forged (or corrupted) on the vehicle's own key
    assert watch.all_done
    watch.on_status(key, _status(False))  # the agent's next status: still surveying
    assert not watch.all_done
    watch.on_status(key, _status(True))  # really done, then it leaves: final
    watch.on_leave(KEYS.alive("agent", "auv1"))
    watch.on_status(key, _status(False))
    assert watch.all_done and watch.all_left
    watch.on_status(KEYS.telemetry("auv1", "status"), encode(Status(
        vehicle="auv2", t_s=1.0, mode="done", east_m=0.0, north_m=0.0, heading_rad=0.0, cov_xy_m2=np.eye(2),
        path_length_m=1.0, covered_fraction=1.0, acomms_sent=0, acomms_received=0, router_connected=True, done=True)))
    assert watch.done == {"auv1"}  # a status naming another vehicle counts for nobody


def test_a_flood_of_setpoints_is_counted_payload_by_payload_and_steers_nothing() -> None:
    import numpy as np

    from tests.garbage import FLOOD, garbage

    bus = InMemoryBus()
    sim = FleetSimulator(CFG, bus.transport("sim"), KEYS, SimClock(), strict=False).start()
    pub = bus.transport("flooder")
    base = encode(Setpoint(vehicle="zzzzzzzz", t_s=0.0, seq=1, yaw_rad=1.0, speed_mps=1.0, surface=False,
                           recording=True))
    flood = garbage(base, np.random.default_rng(6))
    k = 1
    for i in range(0, FLOOD, 50):  # a keyframe's mail at a time: the mailbox (64) never overflows
        for p in flood[i : i + 50]:
            pub.publish(KEYS.setpoint("auv1"), p, reliable=True)
        sim.step(k)
        k += 1
    s = sim.summary()
    assert sum(s["rejected"].values()) == FLOOD and s["callback_drops"] == {}
    assert "auv1" not in sim._latest  # no garbage was taken for a setpoint
    sim.close()
