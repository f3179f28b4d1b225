"""The subscriber side over the in-memory transport: newest wins, counted items kept, bad input counted."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.errors import RejectedInput
from fleet.keys import FleetKeys
from fleet.transport.memory import InMemoryBus, InMemoryTransport
from fleet.transport.port import LatestState
from fleet.wire.codec import encode
from fleet.wire.messages import FaultsApplied, MapImage, PacketEvent
from shoreside.feed import TelemetryFeed

KEYS = FleetKeys("t")


def map_msg(v: str, t: float) -> MapImage:
    return MapImage(vehicle=v, t_s=t, origin_east_m=0.0, origin_north_m=0.0, cell_m=1.0,
                    image=np.zeros((2, 3), np.uint8))


def ev(i: int) -> PacketEvent:
    return PacketEvent(kind="tx", packet_id=i, sender="a", receiver=None, fate="accepted", reason=None,
                       send_time_s=float(i), due_time_s=None, published_s=float(i), rate=1, n_bytes=10, airtime_s=1.0)


def setup(strict: bool = True) -> tuple[InMemoryBus, InMemoryTransport, TelemetryFeed]:
    bus = InMemoryBus()
    pub = InMemoryTransport(bus, "agent")
    feed = TelemetryFeed(InMemoryTransport(bus, "dashboard"), KEYS, strict=strict).start()
    return bus, pub, feed


def test_newest_map_wins_and_every_event_is_kept() -> None:
    bus, pub, feed = setup()
    for t in range(5):
        pub.publish(KEYS.telemetry("a", "map"), encode(map_msg("a", float(t))), reliable=False)
    for i in range(50):
        pub.publish(KEYS.emulator_events, encode(ev(i)), reliable=True)
    bus.pump()
    items = feed.drain()
    maps = [m for k, m in items if isinstance(m, MapImage)]
    events = [m for k, m in items if isinstance(m, PacketEvent)]
    assert [m.t_s for m in maps] == [4.0]
    assert [e.packet_id for e in events] == list(range(50))
    assert feed.stats()["telemetry_replaced"] == 4
    assert feed.drain() == []


def test_catch_up_reads_the_latest_state() -> None:
    _bus, pub, feed = setup()
    st = LatestState(pub, KEYS.state("a", "map").rsplit("/", 1)[0] + "/*")
    st.update(KEYS.state("a", "map"), encode(map_msg("a", 42.0)))
    applied = LatestState(pub, KEYS.faults_applied)
    applied.update(KEYS.faults_applied, encode(FaultsApplied(request_id="r", ok=True, error=None, applied_at_s=1.0, active=())))
    assert feed.catch_up() == 2
    items = [m for _, m in feed.drain()]
    assert any(isinstance(m, MapImage) and m.t_s == 42.0 for m in items)
    assert any(isinstance(m, FaultsApplied) for m in items)


def test_bad_payloads_are_counted_not_raised_when_not_strict() -> None:
    bus, pub, feed = setup(strict=False)
    pub.publish(KEYS.telemetry("a", "map"), b"\x00garbage", reliable=False)
    pub.publish(KEYS.telemetry("b", "map"), encode(map_msg("a", 1.0)), reliable=False)  # a's map on b's key
    pub.publish(KEYS.emulator_events, b"nope", reliable=True)
    bus.pump()
    assert feed.drain() == []
    assert feed.rejections.total == 3


def test_bad_payload_raises_when_strict() -> None:
    bus, pub, feed = setup(strict=True)
    pub.publish(KEYS.telemetry("a", "status"), b"\x00garbage", reliable=False)
    bus.pump()
    with pytest.raises(RejectedInput):
        feed.drain()


def test_counted_queue_is_bounded() -> None:
    bus = InMemoryBus()
    pub = InMemoryTransport(bus, "agent")
    feed = TelemetryFeed(InMemoryTransport(bus, "dashboard"), KEYS, counted_capacity=10).start()
    for i in range(25):
        pub.publish(KEYS.emulator_events, encode(ev(i)), reliable=True)
    bus.pump()
    assert len(feed.drain()) == 10 and feed.stats()["counted_queue_full"] == 15
