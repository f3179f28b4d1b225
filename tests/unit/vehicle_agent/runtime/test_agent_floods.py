"""10^4 random and mutated payloads on each key an agent reads: every one rejected and counted, nothing raised."""

from __future__ import annotations

import numpy as np

from fleet.config import load_config
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import encode
from fleet.wire.messages import SimFrame, TxReport
from tests.conftest import REPO
from tests.garbage import FLOOD, garbage
from vehicle_agent.drivers.sim import SimDriver

KEYS = FleetKeys("unit")
CFG = load_config(REPO / "configs" / "single_auv.toml")


def test_a_flood_on_the_agents_receive_key_is_counted_payload_by_payload() -> None:
    from vehicle_agent.runtime.agent_process import VehicleAgent

    bus = InMemoryBus()
    t = bus.transport("agent")
    agent = VehicleAgent("auv1", CFG, t, SimDriver("auv1", CFG, t, KEYS), KEYS, strict=False)
    base = encode(TxReport(seq=1, packet_id=1, sender="zzzzzzzz", accepted=True, reason=None, send_time_s=0.0,
                           rate=1, n_bytes=10, n_frames=1, airtime_s=1.0))
    flood = garbage(base, np.random.default_rng(1))
    with agent:
        pub = bus.transport("flooder")
        for i in range(0, FLOOD, 1000):  # within the bounded queue, drained as the agent's loop drains it
            for p in flood[i : i + 1000]:
                pub.publish(KEYS.acoustic_rx("auv1"), p, reliable=True)
            agent._drain_rx()
    assert agent.rejections.total == FLOOD and agent._rx_overflow == 0
    assert not agent._arrivals and agent.counts["tx_accepted"] == 0


def test_a_flood_of_keyframes_is_counted_and_hands_on_nothing() -> None:
    bus = InMemoryBus()
    drv = SimDriver("auv1", CFG, bus.transport("agent"), KEYS, rejections=RejectionCounter("t", strict=False))
    drv.start()
    base = encode(SimFrame(vehicle="zzzzzzzz", index=5, t_s=5.0, dt_s=1.0, dvl_forward_mps=1.0, dvl_left_mps=0.0,
                           compass_heading_rad=0.0, depth_m=0.0, gps=None))
    pub = bus.transport("flooder")
    handed = 0
    for i, p in enumerate(garbage(base, np.random.default_rng(2))):
        pub.publish(KEYS.sim_frames("auv1"), p, reliable=True)
        if i % 1000 == 999:
            handed += len(drv.poll(0.0).frames)
    stats = drv.stats()
    assert handed == 0 and sum(stats["rejected"].values()) == FLOOD and stats["queue_overflow"] == 0
    assert stats.get("history_queries", 0) == 0
