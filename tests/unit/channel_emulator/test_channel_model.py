"""The acoustic channel model: physics, modem table, TDMA, collisions, loss models, faults and counters."""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from channel_emulator.channel_model import (
    DROP_REASONS,
    ChannelModel,
    ChannelParams,
    FaultSettings,
    RxEvent,
    TxEvent,
    measured_range_m,
)
from channel_emulator.loss_models import (
    NO_LOSS,
    BernoulliLoss,
    FieldLoss,
    GilbertElliottLoss,
    LossModel,
    RangeLoss,
    gilbert_from,
    loss_from,
)
from fleet.errors import ConfigError
from fleet.modem import MODEM_RATES, airtime_s, project_range_2d, split_frames

Positions = Mapping[str, Sequence[float]]
EXACT = ChannelParams(range_sigma_m=0.0, loss=NO_LOSS)


def model(params: ChannelParams = EXACT, seed: int = 1) -> ChannelModel:
    return ChannelModel(params, np.random.default_rng(seed))


def send_and_drain(
    m: ChannelModel, sender: str, t_s: float, payload: bytes, pos: Positions, rate: int | None = None
) -> tuple[TxEvent, dict[str, RxEvent]]:
    tx = m.transmit(sender, t_s, payload, pos, rate=rate)
    return tx, {e.receiver: e for e in m.due(math.inf)}


def link_fates(params: ChannelParams, n: int, pos: Positions, *, payload: bytes = b"x" * 20) -> list[RxEvent]:
    """``n`` transmissions from ``a``, 10 s apart, drained as they go; all of a's copies in order."""
    m = model(params, seed=7)
    out: list[RxEvent] = []
    for i in range(n):
        m.transmit("a", 10.0 * i, payload, pos)
        out.extend(m.due(10.0 * i + 9.0))
    return out


# -------------------------------------------------------------------------------------- modem, physics


def test_time_of_flight_and_airtime_exact() -> None:
    m = model()
    pos = {"a": (0.0, 0.0, 5.0), "b": (300.0, 400.0, 5.0), "c": (0.0, 0.0, 755.0)}
    tx, rx = send_and_drain(m, "a", 100.0, b"\x01" * 32, pos, rate=0)
    assert tx.accepted and tx.receivers == ("b", "c")
    assert tx.airtime_s == pytest.approx(1.0 + 32 * 8 / 80.0, abs=1e-12)  # 4.2 s
    assert rx["b"].due_time_s == pytest.approx(100.0 + 4.2 + 500.0 / 1500.0, abs=1e-12)
    assert rx["c"].due_time_s == pytest.approx(100.0 + 4.2 + 0.5, abs=1e-12)  # 750 m of depth
    for e in rx.values():
        assert e.fate == "delivered" and e.payload == b"\x01" * 32
        assert e.arrival_time_s == e.due_time_s  # no ranging noise
        assert e.range_3d_measured_m == pytest.approx(e.range_3d_true_m, abs=1e-9)
    assert rx["b"].range_3d_true_m == pytest.approx(500.0)
    assert airtime_s(5, 2048, overhead_s=1.0) == pytest.approx(1.0 + 16384 / 5400.0)
    assert airtime_s(1, 192, overhead_s=0.5) == pytest.approx(0.5 + 1536 / 520.0)


def test_too_large_refused_never_truncated_and_rate_5_carries_2048() -> None:
    m = model()
    pos = {"a": (0.0, 0.0, 0.0), "b": (100.0, 0.0, 0.0)}
    t = 0.0
    for rate, ok in ((0, 32), (1, 192), (2, 192), (3, 512), (4, 512), (5, 2048)):
        assert MODEM_RATES[rate].max_bytes == ok
        too_big = m.transmit("a", t, bytes(ok + 1), pos, rate=rate)
        assert not too_big.accepted and too_big.reason == "too_large" and not too_big.receivers
        payload = bytes(i % 251 for i in range(ok))
        tx, rx = send_and_drain(m, "a", t, payload, pos, rate=rate)
        assert tx.accepted and tx.n_frames == MODEM_RATES[rate].frames
        assert rx["b"].payload == payload and len(rx["b"].frames) == tx.n_frames
        assert b"".join(rx["b"].frames) == payload
        t += 20.0
    assert split_frames(bytes(range(100)), 1) == (bytes(range(64)), bytes(range(64, 100)))
    c = m.counters
    assert c.refused == {"too_large": 6} and c.transmitted == 6 and c.sent == 6 == c.delivered


def test_unknown_sender_bad_position_and_bad_rate_are_refused_and_counted() -> None:
    m = model()
    assert m.transmit("z", 0.0, b"x", {"a": (0.0, 0.0, 0.0)}).reason == "unknown_sender"
    assert (
        m.transmit("a", 0.0, b"x", {"a": (0.0, 0.0, 0.0), "b": (math.nan, 0.0, 0.0)}).reason == "bad_position"
    )
    assert m.transmit("a", 0.0, b"x", {"a": (0.0, 0.0, 0.0)}, rate=6).reason == "bad_rate"
    assert m.counters.refused_by == {"z": {"unknown_sender": 1}, "a": {"bad_position": 1, "bad_rate": 1}}
    assert m.pending == 0


def test_time_going_backwards_is_a_programming_error() -> None:
    m = model()
    pos = {"a": (0.0, 0.0, 0.0), "b": (1500.0, 0.0, 0.0)}
    m.transmit("a", 10.0, b"x", pos)
    with pytest.raises(ValueError, match="back in time"):
        m.transmit("b", 9.0, b"x", pos)
    m.due(20.0)
    with pytest.raises(ValueError, match="back in time"):
        m.transmit("b", 11.0, b"x", pos)  # a's packet, released at ~12.0, has already arrived
    with pytest.raises(ValueError, match="finite"):
        m.transmit("b", math.nan, b"x", pos)


# ------------------------------------------------------------------------------------------------ TDMA


def test_tdma_refuses_outside_the_slot_and_gives_next_slot_start() -> None:
    p = ChannelParams(range_sigma_m=0.0, loss=NO_LOSS, tdma_order=("a", "b"), tdma_slot_s=10.0, guard_s=3.0)
    m = model(p)
    pos = {"a": (0.0, 0.0, 0.0), "b": (1500.0, 0.0, 0.0)}
    assert m.transmit("a", 0.0, bytes(32), pos, rate=0).accepted  # 4.2 s, ends by 7 s
    assert m.transmit("a", 2.0, bytes(8), pos, rate=0).reason == "busy"
    assert m.transmit("b", 3.0, bytes(8), pos, rate=0).reason == "outside_slot"
    assert m.transmit("a", 5.0, bytes(32), pos, rate=0).reason == "slot_overrun"  # would end at 9.2 > 7
    m.due(10.0)
    assert m.transmit("b", 10.0, bytes(32), pos, rate=0).accepted
    assert m.transmit("a", 12.0, bytes(8), pos, rate=0).reason == "outside_slot"
    assert m.transmit("c", 15.0, bytes(8), {**pos, "c": (0.0, 1.0, 0.0)}).reason == "outside_slot"
    assert m.next_slot_start("a", 0.0) == 0.0
    assert m.next_slot_start("a", 0.5) == 20.0
    assert m.next_slot_start("b", 0.0) == 10.0
    assert m.next_slot_start("b", 10.0) == 10.0
    assert m.next_slot_start("b", 30.0 + 1e-12) == 30.0  # round-off at the boundary
    assert p.slot_owner(19.999) == "b" and p.slot_owner(20.0) == "a"
    with pytest.raises(ValueError, match="owns no TDMA slot"):
        m.next_slot_start("c", 0.0)
    assert EXACT.next_slot_start("a", 12.3) == 12.3  # no TDMA
    assert m.counters.refused == {"busy": 1, "outside_slot": 3, "slot_overrun": 1}


# ------------------------------------------------------------------------------ collisions, half duplex


def test_overlapping_arrivals_collide_and_transmitting_receivers_are_deaf() -> None:
    m = model()
    pos = {"a": (0.0, 0.0, 0.0), "b": (3000.0, 0.0, 0.0), "c": (1500.0, 0.0, 0.0)}
    m.transmit("a", 0.0, bytes(32), pos, rate=0)  # on the water 0-4.2 s; at c 1.0-5.2 s, at b 2.0-6.2 s
    m.transmit("b", 1.0, bytes(32), pos, rate=0)  # on the water 1-5.2 s; at c 2.0-6.2 s, at a 3.0-7.2 s
    ev = {(e.sender, e.receiver): e for e in m.due(math.inf)}
    assert ev["a", "c"].reason == ev["b", "c"].reason == "collision"
    assert ev["a", "b"].reason == "half_duplex"  # b started sending after a's copy was scheduled
    assert ev["b", "a"].reason == "half_duplex"  # a was still sending when b's copy was scheduled
    assert all(e.fate == "dropped" and e.arrival_time_s is None and e.payload is None for e in ev.values())

    m.transmit("a", 20.0, bytes(32), pos, rate=0)  # at c 21.0-25.2 s
    m.transmit("b", 26.3, bytes(32), pos, rate=0)  # after a's copy reached b; at c 27.3-31.5 s
    ev = {(e.sender, e.receiver): e for e in m.due(math.inf)}
    assert all(e.fate == "delivered" for e in ev.values())
    c = m.counters
    assert c.dropped == {"collision": 2, "half_duplex": 2} and c.delivered == 4 and c.pending == 0


def test_blacked_out_signals_do_not_collide_but_lost_ones_do() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (3000.0, 0.0, 0.0), "c": (1500.0, 0.0, 0.0)}
    m = model()
    m.apply_faults(FaultSettings(link=("a", "c"), blackout=True))
    m.transmit("a", 0.0, bytes(32), pos, rate=0)
    m.transmit("b", 1.0, bytes(32), pos, rate=0)
    ev = {(e.sender, e.receiver): e for e in m.due(math.inf)}
    assert ev["a", "c"].reason == "blackout" and ev["b", "c"].fate == "delivered"

    m = model(
        ChannelParams(range_sigma_m=0.0, link_loss={("a", "c"): FieldLoss(sync_loss=1.0)}, loss=NO_LOSS)
    )
    m.transmit("a", 0.0, bytes(32), pos, rate=0)
    m.transmit("b", 1.0, bytes(32), pos, rate=0)
    ev = {(e.sender, e.receiver): e for e in m.due(math.inf)}
    assert ev["a", "c"].reason == ev["b", "c"].reason == "collision"  # an undetected signal still jams


# ------------------------------------------------------------------------------------------ loss models


def test_bernoulli_loss_rate_within_three_standard_errors() -> None:
    p, n = 0.2, 20000
    fates = link_fates(
        ChannelParams(range_sigma_m=0.0, loss=BernoulliLoss(p=p)), n, {"a": (0, 0, 0), "b": (900, 0, 0)}
    )
    assert len(fates) == n
    lost = sum(e.reason == "bernoulli" for e in fates)
    assert {e.fate for e in fates} == {"delivered", "dropped"}
    assert abs(lost / n - p) < 3 * math.sqrt(p * (1 - p) / n)


def test_gilbert_elliott_mean_loss_and_burst_length_within_ten_percent() -> None:
    ge = gilbert_from(0.2, 4.0)
    assert ge.mean_loss == pytest.approx(0.2) and ge.mean_burst_packets == pytest.approx(4.0)
    fates = link_fates(ChannelParams(range_sigma_m=0.0, loss=ge), 20000, {"a": (0, 0, 0), "b": (900, 0, 0)})
    lost = [e.reason == "gilbert" for e in fates]
    bursts: list[int] = []
    run = 0
    for x in [*lost, False]:
        if x:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    assert sum(lost) / len(lost) == pytest.approx(0.2, rel=0.1)
    assert float(np.mean(bursts)) == pytest.approx(4.0, rel=0.1)
    with pytest.raises(ValueError, match="not reachable"):
        gilbert_from(0.9, 2.0)
    assert gilbert_from(1.0, 3.0).mean_loss == 1.0


def test_range_dependent_loss_rises_with_range() -> None:
    rl = RangeLoss(range_50_m=2000.0, range_scale_m=300.0)
    ranges = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
    pos: dict[str, tuple[float, float, float]] = {"a": (0.0, 0.0, 0.0)}
    pos.update({f"r{i}": (0.0, r, 0.0) for i, r in enumerate(ranges)})
    fates = link_fates(ChannelParams(range_sigma_m=0.0, loss=rl), 3000, pos)
    rate = [np.mean([e.reason == "range_loss" for e in fates if e.receiver == f"r{i}"]) for i in range(5)]
    assert all(x < y for x, y in itertools.pairwise(rate))
    assert rate[2] == pytest.approx(0.5, abs=0.04)
    assert rl.probability(0.0) < 0.01 and rl.probability(1e9) == 1.0


@given(r1=st.floats(0, 1e5), r2=st.floats(0, 1e5), r50=st.floats(0, 1e4), scale=st.floats(1, 1e4))
def test_range_loss_probability_is_monotone_and_a_probability(
    r1: float, r2: float, r50: float, scale: float
) -> None:
    rl = RangeLoss(range_50_m=r50, range_scale_m=scale)
    lo, hi = sorted((r1, r2))
    assert 0.0 <= rl.probability(lo) <= rl.probability(hi) <= 1.0


def test_field_taxonomy_sync_complete_and_frame_loss() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (750.0, 0.0, 0.0)}
    payload = bytes(range(150))  # rate 1: 3 frames of 64 B (64, 64, 22)
    sync = link_fates(
        ChannelParams(range_sigma_m=0.0, loss=FieldLoss(sync_loss=1.0)), 20, pos, payload=payload
    )
    assert all(e.fate == "dropped" and e.reason == "sync_loss" for e in sync)
    assert all(e.payload is None and e.arrival_time_s is None and e.range_3d_measured_m is None for e in sync)
    assert all(e.frames == () and e.frame_mask == () for e in sync)

    complete = FieldLoss(sync_loss=0.0, complete_loss=1.0, frame_loss=0.0)
    ro = link_fates(ChannelParams(range_sigma_m=0.0, loss=complete), 20, pos, payload=payload)
    assert all(e.fate == "range_only" and e.payload is None and e.frames == () for e in ro)
    assert all(e.range_3d_measured_m == pytest.approx(750.0) for e in ro)
    assert all(e.frame_mask == (False, False, False) for e in ro)

    frames = FieldLoss(sync_loss=0.0, complete_loss=0.0, frame_loss=0.5)
    ev = link_fates(ChannelParams(range_sigma_m=0.0, loss=frames), 400, pos, payload=payload)
    fates = Counter(e.fate for e in ev)
    assert set(fates) == {"delivered", "partial", "range_only"}
    assert fates["partial"] / 400 == pytest.approx(0.75, abs=0.07)  # 1 - 0.5³ - 0.5³
    chunks = split_frames(payload, 1)
    for e in ev:
        if e.fate == "partial":
            assert len(e.frame_mask) == 3 and any(e.frame_mask) and not all(e.frame_mask)
            assert e.frames == tuple(f for f, k in zip(chunks, e.frame_mask, strict=True) if k)
            assert e.payload is None and e.range_3d_measured_m == pytest.approx(750.0)


def test_field_default_loses_about_twenty_percent_and_loss_from_is_exact() -> None:
    assert FieldLoss().mean_loss == pytest.approx(0.2, abs=0.02)
    for p in (0.0, 0.2, 0.5, 1.0):
        fl = loss_from("field", p)
        assert isinstance(fl, FieldLoss) and fl.payload_loss(1) == pytest.approx(p)
        ge = loss_from("gilbert", p)
        assert isinstance(ge, GilbertElliottLoss) and ge.mean_loss == pytest.approx(p)
        assert loss_from("bernoulli", p) == BernoulliLoss(p=p)
    with pytest.raises(ValueError, match="range"):
        loss_from("range", 0.3)
    fates = link_fates(ChannelParams(range_sigma_m=0.0), 4000, {"a": (0, 0, 0), "b": (900, 0, 0)})
    assert sum(e.fate != "delivered" for e in fates) / 4000 == pytest.approx(FieldLoss().mean_loss, abs=0.02)


# ------------------------------------------------------------------------------------------------ faults


def test_blackout_drops_everything_on_that_link_only() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (900.0, 0.0, 0.0), "c": (0.0, 900.0, 0.0)}
    m = model()
    m.apply_faults(FaultSettings(link=("a", "b"), blackout=True))
    for i, s in enumerate(("a", "b", "c") * 10):
        m.transmit(s, 10.0 * i, b"hello", pos)
    ev = m.due(math.inf)
    cut = {("a", "b"), ("b", "a")}
    assert all(e.reason == "blackout" for e in ev if (e.sender, e.receiver) in cut)
    assert all(e.fate == "delivered" for e in ev if (e.sender, e.receiver) not in cut)
    assert m.counters.dropped == {"blackout": 20}

    m = model()
    m.apply_faults(FaultSettings(link=("a", "b"), both_ways=False, blackout=True))
    _, rx = send_and_drain(m, "b", 0.0, b"x", pos)
    assert rx["a"].fate == "delivered"
    _, rx = send_and_drain(m, "a", 10.0, b"x", pos)
    assert rx["b"].reason == "blackout" and rx["c"].fate == "delivered"


def test_range_limit_and_acoustic_horizon() -> None:
    pos = {
        "a": (0.0, 0.0, 0.0),
        "near": (600.0, 0.0, 0.0),
        "far": (0.0, 1200.0, 0.0),
        "beyond": (0, 20000.0, 0),
    }
    m = model()
    _, rx = send_and_drain(m, "a", 0.0, b"x", pos)
    assert rx["beyond"].reason == "out_of_range" and rx["far"].fate == "delivered"
    m.apply_faults(FaultSettings(range_limit_m=1000.0))
    _, rx = send_and_drain(m, "a", 20.0, b"x", pos)
    assert rx["far"].reason == "out_of_range" and rx["near"].fate == "delivered"
    assert rx["beyond"].reason == "out_of_range"


def test_faults_apply_to_later_transmissions_not_to_those_in_flight() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (1500.0, 0.0, 0.0)}
    m = model()
    m.transmit("a", 0.0, b"before", pos)
    m.apply_faults(FaultSettings(loss=loss_from("gilbert", 1.0)))
    assert m.faults == (FaultSettings(loss=loss_from("gilbert", 1.0)),)
    m.transmit("b", 3.0, b"after", pos)  # a's packet is still in flight to b (arrives at ~2.09 s)
    ev = {e.sender: e for e in m.due(math.inf)}
    assert ev["a"].fate == "delivered" and ev["a"].payload == b"before"
    for i in range(1, 6):
        _, rx = send_and_drain(m, "a", 20.0 * i, b"x", pos)
        assert rx["b"].reason == "gilbert"
    m.clear_faults()
    assert m.faults == ()
    _, rx = send_and_drain(m, "a", 200.0, b"x", pos)
    assert rx["b"].fate == "delivered"


def test_fault_scopes_inherit_and_rate_override_refuses_what_does_not_fit() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (900.0, 0.0, 0.0), "c": (0.0, 900.0, 0.0)}
    m = model()
    m.apply_faults(FaultSettings(blackout=True))
    m.apply_faults(FaultSettings(link=("a", "b"), blackout=False, rate=0))
    tx, rx = send_and_drain(m, "a", 0.0, bytes(32), pos, rate=5)
    assert tx.rate == 0 and rx["b"].fate == "delivered" and rx["c"].reason == "blackout"
    tx = m.transmit("b", 10.0, bytes(64), pos, rate=1)
    assert not tx.accepted and tx.reason == "too_large" and tx.rate == 0
    tx, rx = send_and_drain(m, "c", 20.0, bytes(64), pos, rate=1)
    assert tx.accepted and tx.rate == 1 and {e.reason for e in rx.values()} == {"blackout"}
    m.apply_faults(FaultSettings(link=("a", "b"), range_limit_m=100.0))  # replaces that scope
    _, rx = send_and_drain(m, "a", 30.0, bytes(64), pos)
    assert rx["b"].reason == "out_of_range" and rx["c"].reason == "blackout"
    assert len(m.faults) == 2


def test_invalid_settings_fail_with_one_line_naming_them() -> None:
    with pytest.raises(ConfigError, match=r"^channel\.sound_speed_mps must be a sound speed .* got -1"):
        model(ChannelParams(sound_speed_mps=-1.0))
    with pytest.raises(ConfigError, match=r"channel\.loss\.p must be a probability in \[0, 1\], got 1\.5"):
        model(ChannelParams(loss=BernoulliLoss(p=1.5)))
    with pytest.raises(ConfigError, match=r"channel\.guard_s"):
        model(ChannelParams(guard_s=10.0))
    m = model()
    with pytest.raises(ConfigError, match=r"faults\.rate must be a modem rate in \[0, 5\], got 9"):
        m.apply_faults(FaultSettings(rate=9))
    with pytest.raises(ConfigError, match=r"faults\.link"):
        m.apply_faults(FaultSettings(link=("a", "a")))
    with pytest.raises(ConfigError, match=r"faults\.loss\.p_bad_to_good"):
        m.apply_faults(FaultSettings(loss=GilbertElliottLoss(p_bad_to_good=2.0)))
    assert m.faults == ()


def test_seeded_runs_are_reproducible() -> None:
    pos = {"a": (0.0, 0.0, 0.0), "b": (900.0, 10.0, 3.0), "c": (50.0, 900.0, 9.0)}

    def run(seed: int) -> list[RxEvent]:
        m = ChannelModel(ChannelParams(), np.random.default_rng(seed))
        out: list[RxEvent] = []
        for i in range(60):
            m.transmit("abc"[i % 3], 7.0 * i, bytes(100), pos)
            out += m.due(7.0 * i + 6.0)
        return out + m.due(math.inf)

    assert run(3) == run(3)
    assert run(3) != run(4)


# ----------------------------------------------------------------------------------- counters, property

NAMES = ("v1", "v2", "v3", "v4")

losses: st.SearchStrategy[LossModel] = st.one_of(
    st.builds(BernoulliLoss, p=st.floats(0, 1)),
    st.builds(lambda m, b: gilbert_from(m, b), st.floats(0, 0.7), st.floats(3, 10)),
    st.builds(RangeLoss, range_50_m=st.floats(0, 5000), range_scale_m=st.floats(10, 1000)),
    st.builds(
        FieldLoss, sync_loss=st.floats(0, 1), complete_loss=st.floats(0, 1), frame_loss=st.floats(0, 1)
    ),
)
faults = st.builds(
    FaultSettings,
    link=st.none() | st.lists(st.sampled_from(NAMES), min_size=2, max_size=2, unique=True).map(tuple),
    both_ways=st.booleans(),
    loss=st.none() | losses,
    rate=st.none() | st.integers(0, 5),
    blackout=st.none() | st.booleans(),
    range_limit_m=st.none() | st.floats(100, 5000),
)
transmissions = st.tuples(
    st.just("tx"), st.sampled_from(NAMES), st.floats(0, 4), st.integers(0, 250), st.none() | st.integers(0, 6)
)
ops = st.lists(
    st.one_of(
        transmissions,
        transmissions,
        transmissions,
        st.tuples(st.just("fault"), faults),
        st.tuples(st.just("clear")),
        st.tuples(st.just("due"), st.floats(0, 15)),
    ),
    max_size=60,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), tdma=st.booleans(), script=ops)
def test_counters_balance_exactly_per_reason_and_per_link(seed: int, tdma: bool, script: list[tuple]) -> None:
    rng = np.random.default_rng(seed)
    params = ChannelParams(tdma_order=NAMES[:3] if tdma else (), tdma_slot_s=8.0, guard_s=1.0)
    m = ChannelModel(params, rng)
    pos_rng = np.random.default_rng(seed + 1)
    t = 0.0
    seen: dict[tuple[str, str], Counter[str]] = {}
    refused: Counter[str] = Counter()
    sent: Counter[tuple[str, str]] = Counter()

    def check(events: list[RxEvent]) -> None:
        for e in events:
            key = e.reason if e.fate == "dropped" and e.reason else e.fate
            seen.setdefault((e.sender, e.receiver), Counter())[key] += 1
        c = m.counters
        assert c.sent == c.accounted == sum(sent.values())
        assert c.refused == dict(+refused)
        assert set(c.dropped) <= set(DROP_REASONS)
        for link, lc in c.links.items():
            got = seen.get(link, Counter())
            assert lc.sent == lc.accounted == sent[link]
            assert lc.delivered == got["delivered"] and lc.range_only == got["range_only"]
            assert lc.partial == got["partial"]
            assert dict(lc.dropped) == {r: n for r, n in got.items() if r in DROP_REASONS}
            assert lc.pending == lc.sent - sum(got.values())
        assert c.pending == m.pending

    for op in script:
        if op[0] == "tx":
            _, who, dt, size, rate = op
            t += dt
            pos = {n: tuple(pos_rng.uniform((-3000, -3000, 0), (3000, 3000, 200))) for n in NAMES}
            tx = m.transmit(who, t, bytes(size), pos, rate=rate)
            if tx.accepted:
                sent.update((who, r) for r in tx.receivers)
            else:
                assert tx.reason is not None and not tx.receivers
                refused[tx.reason] += 1
            check([])
        elif op[0] == "fault":
            m.apply_faults(op[1])
        elif op[0] == "clear":
            m.clear_faults()
        else:
            t += op[1]
            events = m.due(t)
            assert all(e.due_time_s <= t for e in events)
            assert [e.due_time_s for e in events] == sorted(e.due_time_s for e in events)
            check(events)
    check(m.due(math.inf))
    assert m.pending == 0 and m.counters.pending == 0


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sigma=st.floats(0.5, 10.0),
    rx=st.tuples(st.floats(-4000, 4000), st.floats(-4000, 4000), st.floats(0, 300)),
)
def test_measured_range_error_is_unbiased_with_std_range_sigma(
    seed: int, sigma: float, rx: tuple[float, float, float]
) -> None:
    n = 2000
    m = ChannelModel(ChannelParams(range_sigma_m=sigma, loss=NO_LOSS), np.random.default_rng(seed))
    pos = {"a": (0.0, 0.0, 10.0), "b": rx}
    err = []
    for i in range(n):
        m.transmit("a", 20.0 * i, bytes(40), pos)
        for e in m.due(20.0 * i + 15.0):
            assert e.range_3d_measured_m is not None
            assert measured_range_m(e, sound_speed_mps=1500.0) == pytest.approx(
                e.range_3d_measured_m, abs=1e-6
            )
            err.append(e.range_3d_measured_m - e.range_3d_true_m)
    assert len(err) == n
    assert float(np.std(err)) == pytest.approx(sigma, rel=0.1)
    assert abs(float(np.mean(err))) < 4.0 * sigma / math.sqrt(n)


@given(r2d=st.floats(0, 1e4), da=st.floats(0, 500), db=st.floats(0, 500))
def test_project_range_2d_inverts_the_slant_range(r2d: float, da: float, db: float) -> None:
    r3d = math.hypot(r2d, da - db)
    assert project_range_2d(r3d, da, db) == pytest.approx(r2d, abs=1e-6 * max(1.0, r3d))
    assert project_range_2d(r3d, db, da) == pytest.approx(r2d, abs=1e-6 * max(1.0, r3d))


def test_project_range_2d_clamps_at_zero() -> None:
    assert project_range_2d(3.0, 10.0, 20.0) == 0.0
    assert project_range_2d(5.0, 0.0, 3.0) == pytest.approx(4.0)
