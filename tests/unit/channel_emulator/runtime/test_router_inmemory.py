"""The channel router over the in-memory transport with a manual clock: timing, fates, faults, counters."""

from __future__ import annotations

import json
import math
import threading
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from channel_emulator.channel_model import ChannelModel, ChannelParams
from channel_emulator.loss_models import NO_LOSS, BernoulliLoss, FieldLoss
from channel_emulator.runtime.router import ChannelRouter, RouterError, RouterSettings
from fleet.clock import SimClock
from fleet.errors import ConfigError
from fleet.keys import FleetKeys
from fleet.modem import airtime_s
from fleet.transport.memory import InMemoryBus, InMemoryTransport
from fleet.wire.codec import CODEC_VERSION, MessageDecodeError, decode, encode
from fleet.wire.messages import (
    AcousticRx,
    AcousticTx,
    FaultCommand,
    FaultsApplied,
    LossSpec,
    Message,
    PacketEvent,
    Truth,
    TxReport,
)

KEYS = FleetKeys("test")
VEHICLES = ("a", "b", "c")
POS: dict[str, tuple[float, float, float]] = {
    "a": (0.0, 0.0, 5.0),
    "b": (1500.0, 0.0, 5.0),
    "c": (0.0, 3000.0, 5.0),
}
EXACT = ChannelParams(range_sigma_m=0.0, loss=NO_LOSS)
C = 1500.0


@dataclass
class Recorder:
    """Everything published on the rx keys and the events key, decoded, with the clock time seen."""

    clock: SimClock
    rx: dict[str, list[tuple[float, Message]]] = field(default_factory=dict)
    events: list[PacketEvent] = field(default_factory=list)
    applied: list[FaultsApplied] = field(default_factory=list)

    def attach(self, t: InMemoryTransport) -> None:
        for v in VEHICLES:
            self.rx[v] = []

            def on_rx(key: str, payload: bytes, v: str = v) -> None:
                self.rx[v].append((self.clock.now_s(), decode(payload)))

            t.subscribe(KEYS.acoustic_rx(v), on_rx)
        t.subscribe(KEYS.emulator_events, lambda k, p: self.events.append(decode(p, PacketEvent)))
        t.subscribe(KEYS.faults_applied, lambda k, p: self.applied.append(decode(p, FaultsApplied)))

    def arrivals(self, v: str) -> list[tuple[float, AcousticRx]]:
        return [(t, m) for t, m in self.rx[v] if isinstance(m, AcousticRx)]

    def reports(self, v: str) -> list[TxReport]:
        return [m for _, m in self.rx[v] if isinstance(m, TxReport)]


@dataclass
class Rig:
    bus: InMemoryBus
    clock: SimClock
    router: ChannelRouter
    agents: dict[str, InMemoryTransport]
    rec: Recorder

    def send(
        self, v: str, payload: bytes, *, send_time_s: float | None = None, rate: int | None = 1, seq: int = 0
    ) -> None:
        msg = AcousticTx(payload=payload, send_time_s=send_time_s, rate=rate, seq=seq)
        self.agents[v].publish(KEYS.acoustic_tx(v), encode(msg), reliable=True)

    def fault(self, **kw: Any) -> None:
        self.agents["a"].publish(KEYS.faults_set, encode(FaultCommand(**kw)), reliable=True)

    def at(self, t_s: float) -> int:
        self.clock.advance_to(t_s)
        return self.router.poll()

    def run_until(self, t_end_s: float) -> None:
        """Poll now, then at every arrival time up to ``t_end_s`` (as the owner thread's timer would)."""
        self.router.poll()
        while True:
            due = self.router.next_due_s()
            if due is None or due > t_end_s:
                break
            self.at(max(due, self.clock.now_s()))
        self.at(max(t_end_s, self.clock.now_s()))


@pytest.fixture
def make(tmp_path: Path) -> Iterator[Any]:
    routers: list[ChannelRouter] = []

    def build(
        params: ChannelParams = EXACT,
        *,
        seed: int = 1,
        positions: Mapping[str, Sequence[float]] | None = POS,
        **kw: Any,
    ) -> Rig:
        bus = InMemoryBus()
        clock = SimClock()
        kw.setdefault("threaded", False)
        router = ChannelRouter(
            model=ChannelModel(params, np.random.default_rng(seed)),
            vehicles=VEHICLES,
            clock=clock,
            keys=KEYS,
            transport=bus.transport("emulator"),
            settings=RouterSettings(initial_positions=positions, **kw),
        )
        router.start()
        routers.append(router)
        rec = Recorder(clock)
        rec.attach(bus.transport("recorder"))
        return Rig(bus, clock, router, {v: bus.transport(v) for v in VEHICLES}, rec)

    yield build
    for r in routers:
        try:
            r.close()
        except RouterError:
            pass


def test_arrivals_are_published_at_their_due_time(make: Any) -> None:
    rig = make()
    payload = bytes(range(20))
    air = airtime_s(1, 20, overhead_s=EXACT.overhead_s)
    rig.send("a", payload, send_time_s=0.0, seq=9)
    rig.at(0.0)
    (report,) = rig.rec.reports("a")
    assert report.accepted and report.seq == 9 and report.receivers == ("b", "c")
    assert report.send_time_s == 0.0 and report.airtime_s == pytest.approx(air)
    assert [e.fate for e in rig.rec.events] == ["accepted"]
    due_b, due_c = 1500.0 / C + air, 3000.0 / C + air
    rig.at(due_b - 1e-6)
    assert rig.rec.arrivals("b") == []
    rig.at(due_b)
    ((t_pub, rx_b),) = rig.rec.arrivals("b")
    assert t_pub == due_b and rx_b.fate == "delivered" and rx_b.payload == payload
    assert rx_b.arrival_time_s == pytest.approx(due_b)
    assert C * (rx_b.arrival_time_s - rx_b.send_time_s - rx_b.airtime_s) == pytest.approx(1500.0)
    assert rig.rec.arrivals("c") == []
    rig.at(due_c)
    ((t_pub, rx_c),) = rig.rec.arrivals("c")
    assert t_pub == due_c and C * (rx_c.arrival_time_s - rx_c.send_time_s - rx_c.airtime_s) == pytest.approx(
        3000.0
    )
    assert rig.rec.arrivals("a") == []  # no copy to the sender
    rx_events = [e for e in rig.rec.events if e.kind == "rx"]
    assert [(e.receiver, e.fate, e.published_s) for e in rx_events] == [
        ("b", "delivered", due_b),
        ("c", "delivered", due_c),
    ]


def test_declared_send_time_is_used_so_latency_does_not_bias_the_range(make: Any) -> None:
    rig = make()
    rig.send("a", b"x" * 10, send_time_s=10.0)
    rig.at(10.25)  # the message reached the emulator 0.25 s late
    assert rig.rec.reports("a")[0].send_time_s == 10.0
    rig.run_until(20.0)
    _, rx = rig.rec.arrivals("b")[0]
    assert C * (rx.arrival_time_s - rx.send_time_s - rx.airtime_s) == pytest.approx(1500.0)


def test_send_times_never_go_back_and_stale_ones_are_replaced(make: Any) -> None:
    rig = make(max_send_lag_s=5.0)
    rig.send("a", b"x", send_time_s=None)
    rig.at(1.0)
    assert rig.rec.reports("a")[-1].send_time_s == 1.0
    rig.send("b", b"x", send_time_s=0.5)  # before a's transmission: clamped to it
    rig.at(1.2)
    assert rig.rec.reports("b")[-1].send_time_s == 1.0
    rig.send("c", b"x", send_time_s=100.0)  # in the future: now
    rig.at(50.0)
    assert rig.rec.reports("c")[-1].send_time_s == 50.0
    rig.send("a", b"x", send_time_s=51.0)  # more than 5 s old at 60: now
    rig.at(60.0)
    assert rig.rec.reports("a")[-1].send_time_s == 60.0
    stats = rig.router.summary()["router"]["stats"]
    assert stats["clamped_send_time"] == 1 and stats["stale_send_time"] == 1


def test_refused_packets_are_reported_to_the_sender(make: Any) -> None:
    rig = make()
    rig.send("a", b"x" * 33, send_time_s=0.0, rate=0)  # rate 0 carries 32 bytes
    rig.send("b", b"x", send_time_s=0.0, rate=9)
    rig.at(0.0)
    (ra,) = rig.rec.reports("a")
    (rb,) = rig.rec.reports("b")
    assert (ra.accepted, ra.reason, rb.reason) == (False, "too_large", "bad_rate")
    assert [(e.sender, e.fate, e.reason) for e in rig.rec.events] == [
        ("a", "refused", "too_large"),
        ("b", "refused", "bad_rate"),
    ]
    assert rig.router.next_due_s() is None
    assert rig.router.counters.refused == {"too_large": 1, "bad_rate": 1}


def test_unknown_position_refuses_the_sender_and_skips_the_receiver(make: Any) -> None:
    rig = make(positions={"a": POS["a"], "b": POS["b"]})
    rig.send("c", b"x", send_time_s=0.0)
    rig.send("a", b"x", send_time_s=0.0)
    rig.at(0.0)
    assert rig.rec.reports("c")[0].reason == "unknown_sender"
    assert rig.rec.reports("a")[0].receivers == ("b",)
    truth = Truth(vehicle="c", t_s=1.0, east_m=0.0, north_m=1500.0, depth_m=5.0)
    rig.agents["c"].publish(KEYS.truth("c"), encode(truth), reliable=False)
    rig.send("a", b"y", send_time_s=10.0)
    rig.at(10.0)
    assert rig.rec.reports("a")[-1].receivers == ("b", "c")
    assert rig.router.positions["c"] == (0.0, 1500.0, 5.0)


@pytest.mark.parametrize(
    ("params", "fate", "reason"),
    [
        (ChannelParams(range_sigma_m=0.0, loss=BernoulliLoss(p=1.0)), "dropped", "bernoulli"),
        (ChannelParams(range_sigma_m=0.0, loss=FieldLoss(sync_loss=1.0)), "dropped", "sync_loss"),
        (
            ChannelParams(range_sigma_m=0.0, loss=FieldLoss(sync_loss=0.0, complete_loss=1.0)),
            "range_only",
            "complete_loss",
        ),
        (ChannelParams(range_sigma_m=0.0, max_range_m=1000.0, loss=NO_LOSS), "dropped", "out_of_range"),
    ],
)
def test_every_copy_gets_an_event_with_its_fate(
    make: Any, params: ChannelParams, fate: str, reason: str
) -> None:
    rig = make(params)
    rig.send("a", b"z" * 30, send_time_s=0.0)
    rig.run_until(100.0)
    rx = [e for e in rig.rec.events if e.kind == "rx"]
    assert [(e.receiver, e.fate, e.reason) for e in rx] == [("b", fate, reason), ("c", fate, reason)]
    arrivals = rig.rec.arrivals("b")
    if fate == "dropped":
        assert arrivals == []  # nothing reaches a receiver that heard nothing
    else:
        (_, m) = arrivals[0]
        assert m.fate == "range_only" and m.payload is None and m.frames == () and m.frame_mask == (False,)


def test_partial_packets_carry_the_surviving_frames(make: Any) -> None:
    params = ChannelParams(
        range_sigma_m=0.0, loss=FieldLoss(sync_loss=0.0, complete_loss=0.0, frame_loss=0.5)
    )
    rig = make(params, seed=4)
    payload = bytes(range(150))  # 3 frames of 64 B at rate 1
    for i in range(10):
        rig.send("a", payload, send_time_s=20.0 * i)
        rig.run_until(20.0 * i + 19.0)
    partial = [m for _, m in rig.rec.arrivals("b") if m.fate == "partial"]
    assert partial, "seeded run should produce a partial packet"
    for m in partial:
        frames = [payload[i * 64 : (i + 1) * 64] for i in range(3)]
        assert m.frames == tuple(f for f, k in zip(frames, m.frame_mask, strict=True) if k)
        assert 0 < sum(m.frame_mask) < 3 and m.payload is None


def test_collision_and_half_duplex_are_events(make: Any) -> None:
    rig = make()
    rig.send("b", b"x" * 20, send_time_s=0.0)
    rig.send("c", b"x" * 20, send_time_s=0.0)  # both reach a overlapping
    rig.run_until(30.0)
    at_a = {(e.sender, e.reason) for e in rig.rec.events if e.kind == "rx" and e.receiver == "a"}
    assert at_a == {("b", "collision"), ("c", "collision")}
    rig.send("a", b"x" * 150, send_time_s=40.0)  # 3.3 s on the water
    rig.send("b", b"x" * 150, send_time_s=40.5)  # b transmits while a's packet reaches it, and vice versa
    rig.at(40.5)
    rig.run_until(80.0)
    late = [e for e in rig.rec.events if e.kind == "rx" and e.send_time_s >= 40.0]
    assert {(e.sender, e.receiver, e.reason) for e in late if e.receiver in ("a", "b")} == {
        ("a", "b", "half_duplex"),
        ("b", "a", "half_duplex"),
    }


TDMA = ChannelParams(range_sigma_m=0.0, loss=NO_LOSS, tdma_order=VEHICLES, tdma_slot_s=10.0, guard_s=3.0)


def test_a_fault_applies_within_one_slot_and_is_published(make: Any) -> None:
    rig = make(TDMA)
    rig.send("a", b"p" * 20, send_time_s=0.0)
    rig.run_until(4.0)
    rig.fault(request_id="f1", loss_model="bernoulli", loss_probability=1.0)
    rig.at(5.0)  # the command arrives during a's slot
    (applied,) = rig.rec.applied
    assert applied.ok and applied.request_id == "f1" and applied.applied_at_s == 5.0
    (spec,) = applied.active
    assert spec.link is None and spec.loss == LossSpec(kind="bernoulli", params=(("p", 1.0),))
    rig.send("b", b"p" * 20, send_time_s=10.0)  # the next slot
    rig.at(10.0)
    rig.run_until(19.0)
    by_sender = {(e.sender, e.fate) for e in rig.rec.events if e.kind == "rx"}
    assert by_sender == {("a", "delivered"), ("b", "dropped")}
    # the latest applied state is also served to late joiners
    ((key, data),) = rig.agents["c"].get(KEYS.faults_applied)
    assert key == KEYS.faults_applied and decode(data, FaultsApplied) == applied
    rig.fault(request_id="f2", action="clear")
    rig.send("c", b"p" * 20, send_time_s=20.0)
    rig.at(20.0)
    rig.run_until(29.0)
    assert rig.rec.applied[-1].ok and rig.rec.applied[-1].active == ()
    assert {e.fate for e in rig.rec.events if e.kind == "rx" and e.sender == "c"} == {"delivered"}


def test_link_faults_blackout_range_limit_and_rate(make: Any) -> None:
    rig = make()
    rig.fault(request_id="1", link=("a", "b"), blackout=True)
    rig.fault(request_id="2", link=("a", "c"), both_ways=False, range_limit_m=2000.0)
    rig.fault(request_id="3", link=("b", "c"), rate=0)
    rig.at(0.0)
    assert [m.ok for m in rig.rec.applied] == [True, True, True]
    rig.send("a", b"x" * 20, send_time_s=0.0)
    rig.run_until(20.0)
    rig.send("b", b"x" * 40, send_time_s=30.0, rate=1)  # the fault forces rate 0: 40 B no longer fit
    rig.at(30.0)
    rig.run_until(40.0)
    reasons = {(e.sender, e.receiver): e.reason for e in rig.rec.events if e.kind == "rx"}
    assert reasons == {("a", "b"): "blackout", ("a", "c"): "out_of_range"}
    assert rig.rec.reports("b")[-1].reason == "too_large" and rig.rec.reports("b")[-1].rate == 0
    rig.fault(request_id="4", action="clear", link=("a", "b"))
    rig.fault(request_id="5", action="show")
    rig.at(41.0)
    assert rig.rec.applied[-1].request_id == "5" and rig.rec.applied[-1].ok


def test_a_fault_command_naming_an_unknown_vehicle_is_refused_and_answered(make: Any) -> None:
    rig = make()
    rig.fault(request_id="bad", link=("a", "zz"), blackout=True)
    rig.at(1.0)
    (ans,) = rig.rec.applied
    assert not ans.ok and ans.request_id == "bad" and ans.error is not None and "not a vehicle" in ans.error
    assert ans.active == ()


@pytest.mark.parametrize(
    ("command", "needle"),
    [
        ({"loss_model": "gilbert"}, "loss_probability is required"),
        ({"loss_model": "bernoulli", "loss_probability": 1.5}, "loss_probability must be a probability"),
        ({"loss_probability": float("nan")}, "loss_probability must be a probability"),
        ({"range_limit_m": -1.0}, "range_limit_m"),
        ({"rate": 7}, "rate must be a modem rate"),
        ({"burst_packets": 0.5}, "burst_packets"),
        ({"link": ("a", "a")}, "two different vehicles"),
    ],
)
def test_an_invalid_fault_command_cannot_be_built_and_one_forged_on_the_wire_is_counted_not_applied(
    make: Any, command: dict[str, Any], needle: str
) -> None:
    with pytest.raises(ValueError, match=needle):
        FaultCommand(request_id="bad", **command)
    # The same values packed by hand (as a foreign sender could) decode to nothing: counted, never applied.
    body = {"request_id": "bad", **{k: list(v) if isinstance(v, tuple) else v for k, v in command.items()}}
    forged = msgpack.packb({"v": CODEC_VERSION, "t": "FaultCommand", "d": body}, use_bin_type=True)
    rig = make(strict=False)
    rig.agents["a"].publish(KEYS.faults_set, forged, reliable=True)
    rig.at(1.0)
    (ans,) = rig.rec.applied  # refused, and nothing is in force
    assert not ans.ok and ans.error == "undecodable fault command" and ans.active == ()
    assert list(rig.router.rejections.as_dict().values()) == [1]  # "type" (the value), or "non_finite" (NaN)


def test_counters_balance_over_a_random_mission(make: Any, tmp_path: Path) -> None:
    params = ChannelParams(tdma_order=VEHICLES, tdma_slot_s=10.0, guard_s=3.0)  # field loss, ranging noise
    path = tmp_path / "traffic.json"
    rig = make(params, seed=11, summary_path=path)
    rng = np.random.default_rng(2)
    sent_tx = 0
    for slot in range(60):
        t0 = 10.0 * slot
        owner = VEHICLES[slot % 3]
        n = int(rng.integers(10, 200))
        rig.send(
            owner,
            bytes(rng.integers(0, 256, n, dtype=np.uint8)),
            send_time_s=t0,
            rate=int(rng.integers(0, 3)),
        )
        sent_tx += 1
        if rng.random() < 0.2:  # an off-slot transmission from someone else
            other = VEHICLES[(slot + 1) % 3]
            rig.send(other, b"x" * 10, send_time_s=t0 + 1.0)
            sent_tx += 1
        if slot in (20, 40):
            rig.fault(request_id=str(slot), loss_model="gilbert", loss_probability=0.5)
        if slot == 30:
            rig.fault(request_id="30", link=("a", "c"), blackout=True)
        rig.at(t0 + 1.0)
        rig.run_until(t0 + 9.5)
    rig.send("a", b"x" * 20, send_time_s=600.0)  # left in flight at close
    rig.at(600.0)
    sent_tx += 1
    summary = rig.router.close()
    traffic = summary["traffic"]
    assert traffic["transmitted"] + sum(traffic["refused"].values()) == sent_tx
    assert traffic["sent"] == (
        traffic["delivered"]
        + traffic["range_only"]
        + traffic["partial"]
        + sum(traffic["dropped"].values())
        + traffic["pending"]
    )
    assert traffic["pending"] == 2
    for name, link in traffic["links"].items():
        assert (
            link["sent"]
            == link["delivered"]
            + link["range_only"]
            + link["partial"]
            + sum(link["dropped"].values())
            + link["pending"]
        ), name
    rx_events = [e for e in rig.rec.events if e.kind == "rx"]
    tx_events = [e for e in rig.rec.events if e.kind == "tx"]
    assert len(tx_events) == sent_tx == sum(len(rig.rec.reports(v)) for v in VEHICLES)
    assert len(rx_events) == traffic["sent"] - traffic["pending"]
    fates = Counter(e.fate for e in rx_events)
    assert fates["delivered"] == traffic["delivered"] and fates["partial"] == traffic["partial"]
    assert fates["range_only"] == traffic["range_only"]
    assert Counter(e.reason for e in rx_events if e.fate == "dropped") == Counter(traffic["dropped"])
    assert (
        sum(len(rig.rec.arrivals(v)) for v in VEHICLES)
        == traffic["delivered"] + traffic["partial"] + traffic["range_only"]
    )
    assert {"outside_slot"} <= set(traffic["refused"])
    assert all(e.published_s == e.due_time_s for e in rx_events)  # polled exactly at each due time
    assert json.loads(path.read_text())["traffic"] == traffic


def test_bad_input_raises_when_strict(make: Any) -> None:
    rig = make(strict=True)
    rig.agents["a"].publish(KEYS.acoustic_tx("a"), b"\xc1garbage", reliable=True)
    with pytest.raises(MessageDecodeError):
        rig.at(1.0)


def test_bad_input_is_counted_when_not_strict(make: Any) -> None:
    rig = make(strict=False)
    a = rig.agents["a"]
    a.publish(KEYS.acoustic_tx("a"), b"\xc1garbage", reliable=True)
    a.publish(KEYS.acoustic_tx("zz"), encode(AcousticTx(payload=b"x")), reliable=True)
    a.publish(
        KEYS.acoustic_tx("a"),
        encode(Truth(vehicle="a", t_s=0, east_m=0, north_m=0, depth_m=0)),
        reliable=True,
    )
    a.publish(
        KEYS.truth("b"),
        encode(Truth(vehicle="a", t_s=0, east_m=0, north_m=0, depth_m=0)),
        reliable=True,
    )
    a.publish(KEYS.faults_set, b"nope", reliable=True)
    rig.send("a", b"ok", send_time_s=1.0)
    rig.at(1.0)
    assert rig.router.rejections.as_dict() == {
        "malformed": 2,
        "unexpected_type": 1,
        "unknown_vehicle": 1,
        "truth_vehicle_mismatch": 1,
    }
    assert rig.rec.reports("a")[0].accepted  # the good packet still went through
    assert rig.rec.applied[0].ok is False and rig.rec.applied[0].request_id == ""


def test_a_full_queue_counts_overflow(make: Any) -> None:
    rig = make(queue_size=2)
    for i in range(5):
        rig.send("a", b"x", send_time_s=float(i), seq=i)
    rig.at(0.0)
    assert [r.seq for r in rig.rec.reports("a")] == [0, 1]
    assert rig.router.summary()["router"]["callback_drops"] == {"acoustic_tx_queue_full": 3}


def test_emulator_announces_itself_with_liveliness(make: Any) -> None:
    rig = make()
    seen: list[tuple[str, str]] = []
    rig.agents["a"].liveliness_subscribe(
        KEYS.all_alive, lambda k: seen.append(("join", k)), lambda k: seen.append(("leave", k))
    )
    rig.router.close()
    assert seen == [
        ("join", KEYS.alive("emulator", "emulator")),
        ("leave", KEYS.alive("emulator", "emulator")),
    ]


def test_owner_thread_delivers_on_its_own(make: Any, tmp_path: Path) -> None:
    rig = make(threaded=True, summary_path=tmp_path / "s.json")
    got = threading.Event()
    report = threading.Event()
    rig.agents["b"].subscribe(KEYS.acoustic_rx("b"), lambda k, p: got.set())
    rig.agents["a"].subscribe(KEYS.acoustic_rx("a"), lambda k, p: report.set())
    rig.send("a", b"x" * 20, send_time_s=0.0)
    assert report.wait(5.0), "the owner thread should take the transmission"
    assert not got.is_set()
    rig.clock.advance_to(10.0)  # past the arrival at b
    assert got.wait(5.0), "the owner thread should release the arrival"
    summary = rig.router.close()
    assert summary["traffic"]["delivered"] >= 1
    assert json.loads((tmp_path / "s.json").read_text())["traffic"]["transmitted"] == 1


def test_owner_thread_failure_surfaces_on_close(make: Any) -> None:
    rig = make(threaded=True, strict=True)
    rig.agents["a"].publish(KEYS.acoustic_tx("a"), b"\xc1", reliable=True)
    deadline = threading.Event()
    for _ in range(500):
        if rig.router.failure is not None:
            break
        deadline.wait(0.01)
    with pytest.raises(RouterError):
        rig.router.close()


def test_router_needs_one_transport_and_vehicles() -> None:
    model = ChannelModel(EXACT, np.random.default_rng(0))
    with pytest.raises(ConfigError):
        ChannelRouter(model=model, vehicles=VEHICLES, clock=SimClock(), keys=KEYS)
    with pytest.raises(ConfigError):
        ChannelRouter(
            model=model, vehicles=(), clock=SimClock(), keys=KEYS, transport=InMemoryBus().transport()
        )


def test_lateness_is_reported(make: Any) -> None:
    rig = make()
    rig.send("a", b"x" * 20, send_time_s=0.0)
    rig.at(0.0)
    rig.at(100.0)  # one late poll releases both copies
    late = rig.router.summary()["router"]["lateness_s"]
    air = airtime_s(1, 20, overhead_s=EXACT.overhead_s)
    assert late["max"] == pytest.approx(100.0 - 1500.0 / C - air)
    assert math.isfinite(late["mean"])
