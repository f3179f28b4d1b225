"""10^4 random and mutated payloads on each key the dashboard reads: each one decoded or rejected, and counted."""

from __future__ import annotations

import numpy as np

from fleet.keys import FleetKeys
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import encode
from fleet.wire.messages import FaultsApplied, PacketEvent, Status, Truth
from shoreside.feed import TelemetryFeed
from tests.garbage import FLOOD, garbage

KEYS = FleetKeys("unit")
STATUS = encode(Status(vehicle="zzzzzzzz", t_s=1.0, mode="survey", east_m=0.0, north_m=0.0, heading_rad=0.0))


def test_every_payload_on_every_key_the_dashboard_reads_is_counted() -> None:
    bus = InMemoryBus()
    feed = TelemetryFeed(bus.transport("dashboard"), KEYS, strict=False).start()
    pub = bus.transport("flooder")
    bases = {
        **{KEYS.telemetry("auv1", t): STATUS for t in ("map", "graph", "plan", "status")},  # type: ignore[arg-type]
        KEYS.truth("auv1"): encode(Truth(vehicle="zzzzzzzz", t_s=1.0, east_m=0.0, north_m=0.0, depth_m=0.0)),
        KEYS.emulator_events: encode(PacketEvent(kind="tx", packet_id=1, sender="zzzzzzzz", receiver=None,
                                                 fate="refused", reason="busy", send_time_s=0.0, due_time_s=None,
                                                 published_s=0.0, rate=1, n_bytes=1, airtime_s=0.0)),
        KEYS.faults_applied: encode(FaultsApplied(request_id="zzzzzzzz", ok=True, error=None, applied_at_s=0.0,
                                                   active=())),
    }
    rng = np.random.default_rng(5)
    for key, base in bases.items():
        before, decoded = feed.rejections.total, 0
        for p in garbage(base, rng):
            pub.publish(key, p, reliable=True)
            decoded += len(feed.drain())  # drained as the render thread drains: nothing replaced unseen
        assert feed.rejections.total - before + decoded == FLOOD, key
        if key.startswith(KEYS.root + "/vehicle/") or "/sim/truth/" in key:
            assert decoded == 0, key  # telemetry and truth name their vehicle: none of these is auv1's
    assert feed.stats().get("counted_queue_full", 0) == 0
