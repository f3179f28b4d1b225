"""Cooperative estimation: the subtraction property, packets in and out, and never counting twice."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import gtsam
import numpy as np
import pytest

from fleet.config import load_config
from fleet.rejections import RejectionCounter
from fleet.wire.messages import AcousticRx
from simulation.runner import FleetRun
from tests.conftest import REPO
from vehicle_agent.cooperative import TdmaSchedule, compose_chain, subtract_head, subtract_tail


def _random_steps(rng: np.random.Generator, n: int) -> list[tuple[gtsam.Pose2, np.ndarray]]:
    steps = []
    for _ in range(n):
        a = rng.normal(size=(3, 3)) * 0.05
        steps.append((gtsam.Pose2(1.0 + rng.normal() * 0.1, rng.normal() * 0.1, rng.normal() * 0.05), a @ a.T + 1e-4 * np.eye(3)))
    return steps


def test_subtraction_recovers_each_segment_of_a_chain() -> None:
    rng = np.random.default_rng(3)
    steps = _random_steps(rng, 30)
    whole = compose_chain(steps)
    head = compose_chain(steps[:12])
    tail = compose_chain(steps[12:])
    got_tail = subtract_head(whole, head)
    got_head = subtract_tail(whole, tail)
    assert got_tail[0].equals(tail[0], 1e-9) and np.allclose(got_tail[1], tail[1], atol=1e-10)
    assert got_head[0].equals(head[0], 1e-9) and np.allclose(got_head[1], head[1], atol=1e-10)


def test_composed_covariance_matches_gtsam_marginals_of_the_chain() -> None:
    rng = np.random.default_rng(5)
    steps = _random_steps(rng, 8)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    pose = gtsam.Pose2()
    values.insert(0, pose)
    for i, (d, q) in enumerate(steps):
        graph.add(gtsam.BetweenFactorPose2(i, i + 1, d, gtsam.noiseModel.Gaussian.Covariance(q)))
        pose = pose.compose(d)
        values.insert(i + 1, pose)
    marg = gtsam.Marginals(graph, values).marginalCovariance(len(steps))
    _, cov = compose_chain(steps)
    assert np.allclose(cov, marg, rtol=1e-4, atol=1e-9)


def test_a_chain_continued_from_its_head_is_the_whole_chain_bit_for_bit() -> None:
    steps = _random_steps(np.random.default_rng(7), 40)
    whole = compose_chain(steps)
    continued = compose_chain(steps[17:], compose_chain(steps[:17]))
    assert continued[0].x() == whole[0].x() and continued[0].y() == whole[0].y()
    assert continued[0].theta() == whole[0].theta() and np.array_equal(continued[1], whole[1])


def test_with_nothing_heard_each_packet_extends_the_last_change_from_the_start() -> None:
    # Every packet lost: each packet's change in pose runs from the start pose. It must be what composing the
    # whole odometry anew gives, bit for bit, while only the keyframes since the last packet are composed.
    fleet = _fleet("channel.loss_model=\"bernoulli\"", "channel.loss_probability=1.0")
    coop = fleet.by_name["auv1"].core.coop
    assert coop is not None
    composed: list[int] = []
    original = coop._step

    def counted(k: int) -> tuple[gtsam.Pose2, np.ndarray]:
        composed.append(k)
        return original(k)

    coop._step = counted  # type: ignore[method-assign]
    checked = 0
    while not fleet.done:
        sent = len(coop.sent_bytes)
        fleet.step()
        if len(coop.sent_bytes) == sent or sent == 0:
            continue
        k_now = coop._odo_from_k + len(coop._odo) - 1
        got = coop._since_memo[0]
        assert got[0] == k_now
        fresh = compose_chain([original(k) for k in range(1, k_now + 1)])
        assert got[1][0].x() == fresh[0].x() and got[1][0].y() == fresh[0].y()
        assert got[1][0].theta() == fresh[0].theta() and np.array_equal(got[1][1], fresh[1])
        checked += 1
    assert checked >= 5 and coop.received == 0
    # Each keyframe composed once, not once per packet.
    assert len(composed) == len(set(composed))


def test_tdma_schedule() -> None:
    s = TdmaSchedule(("a", "b", "c"), 10.0)
    assert s.slot_at(30.0) == 3 and s.slot_at(31.0) is None
    assert s.owner(3) == "a" and s.owner(5) == "c"
    assert s.latest_slot_before("b", 41.0) == 4 and s.latest_slot_before("b", 40.0) == 1
    assert s.latest_slot_before("c", 15.0) is None
    assert s.next_slot_after("a", 3) == 6 and s.next_slot_after("c", 3) == 5


def _fleet(*overrides: str) -> FleetRun:
    cfg = load_config(
        REPO / "configs" / "two_vehicles.toml",
        ["channel.loss_model=\"none\"", "mission.max_duration_s=200", *overrides],
    )
    return FleetRun(cfg)


def _capture(fleet: FleetRun, receiver: str, until_s: float) -> list[AcousticRx]:
    """Run the fleet to ``until_s``, recording what ``receiver`` was handed."""
    got: list[AcousticRx] = []
    core = fleet.by_name[receiver].core
    original = core.on_arrival

    def spy(rx: AcousticRx) -> None:
        got.append(rx)
        original(rx)

    core.on_arrival = spy  # type: ignore[method-assign]
    while fleet.t_s < until_s and not fleet.done:
        fleet.step()
    return got


def test_a_team_exchanges_packets_and_ranges_both_ways() -> None:
    fleet = _fleet()
    while not fleet.done:
        fleet.step()
    for r in fleet.runs:
        s = r.core.acomms_summary()
        assert s["sent"] >= 9 and s["received"] >= 9
        # Every packet of a two-vehicle team without a fix is 40 bytes (docs/packet_budget.md).
        assert s["max_packet_bytes"] <= 61
        assert s["factors"]["ranges"] >= s["received"]  # mine from each arrival, plus the teammate's
        coop = r.core.coop
        assert coop is not None
        names, _, _, ranges = coop.graph()
        assert names and ranges
    tr = fleet.traffic()
    assert tr is not None and tr["range_only"] == 0 and tr["dropped"] == {}
    received = sum(r.core.acomms_summary()["received"] for r in fleet.runs)
    assert tr["delivered"] == received + tr["arrivals_after_end"]


def test_duplicate_and_late_packets_add_nothing() -> None:
    fleet = _fleet()
    got = _capture(fleet, "auv2", 120.0)
    assert len(got) >= 5
    core = fleet.by_name["auv2"].core
    coop = core.coop
    assert coop is not None
    n_factors = len(core.estimator.smoother._graph.factors)
    n_nodes = len(core.estimator.smoother.foreign_nodes())
    for rx in (got[-1], got[-1], got[-3], got[0]):
        core.on_arrival(rx)
    assert len(core.estimator.smoother._graph.factors) == n_factors
    assert len(core.estimator.smoother.foreign_nodes()) == n_nodes
    assert coop.stats["duplicate"] == 4  # each of these slots was used once already


class _HoldTheSecond:
    """A two-vehicle team whose auv2 is not handed its second packet until the test hands it on."""

    def __init__(self) -> None:
        self.fleet = _fleet()
        core = self.fleet.by_name["auv2"].core
        coop = core.coop
        assert coop is not None
        self.coop = coop
        self.factors = lambda: len(core.estimator.smoother._graph.factors)
        self.held: list[AcousticRx] = []
        self.deliver = core.on_arrival

        def hold_the_second(rx: AcousticRx) -> None:
            if not self.held and coop.stats["packets_used"] == 1:
                self.held.append(rx)
                return
            self.deliver(rx)

        core.on_arrival = hold_the_second  # type: ignore[method-assign]

    def step_until(self, done: Callable[[], bool]) -> None:
        while not done():
            self.fleet.step()


def test_a_packet_overtaken_by_a_newer_one_is_stale() -> None:
    team = _HoldTheSecond()
    coop = team.coop
    team.step_until(lambda: coop.stats["packets_used"] >= 3)  # the held one arrives after the next ones
    n_factors = team.factors()
    team.deliver(team.held[0])
    assert coop.stats["stale"] == 1
    assert team.factors() == n_factors
    # The team still converges on the newer packets: the next ones are used.
    used = coop.stats["packets_used"]
    team.step_until(lambda: coop.stats["packets_used"] > used)


def _deliver_held(shift_s: float) -> tuple[dict[str, int], dict[str, int]]:
    """Hold auv2's second packet, then hand it on with its send and arrival times moved by ``shift_s``;
    the estimator's counts before and after."""
    team = _HoldTheSecond()
    team.step_until(lambda: bool(team.held))
    before = dict(team.coop.stats)
    rx = team.held[0]
    team.deliver(dataclasses.replace(rx, send_time_s=rx.send_time_s + shift_s, arrival_time_s=rx.arrival_time_s + shift_s))
    return before, dict(team.coop.stats)


def test_a_packet_the_channel_stamped_off_its_slot_is_used_without_its_range() -> None:
    # After a router outage the channel stamps a late transmission with the time it went out, not its slot's
    # start: the packet's contents still hold (strict: no rejection raised), a range from it does not.
    b0, a0 = _deliver_held(0.0)
    b1, a1 = _deliver_held(0.5)  # stamped half a second into its slot (it reached the channel late)
    assert a0["packets_used"] == b0["packets_used"] + 1 and a1["packets_used"] == b1["packets_used"] + 1
    assert a1.get("off_slot", 0) == 1 and a0.get("off_slot", 0) == 0
    assert a1["ranges"] - b1["ranges"] == a0["ranges"] - b0["ranges"] - 1  # all but the range of my own


def test_corrupt_and_foreign_packets_are_counted_never_raised() -> None:
    fleet = _fleet()
    got = _capture(fleet, "auv2", 60.0)
    core = fleet.by_name["auv2"].core
    assert core.coop is not None
    rej = RejectionCounter("test", strict=False)
    core.coop.rejections = rej
    core.coop.decoder.rejections = rej
    rx = got[-1]
    bad = bytearray(rx.payload or b"")
    bad[5] ^= 0xFF
    rng = np.random.default_rng(1)
    for payload in (bytes(bad), b"", bytes(rng.integers(0, 256, 40, dtype=np.uint8)), (rx.payload or b"")[:-3]):
        core.on_arrival(dataclasses.replace(rx, payload=payload, send_time_s=rx.send_time_s))
    core.on_arrival(dataclasses.replace(rx, sender="intruder"))
    assert sum(rej.counts.values()) == 5
    assert rej.counts["unknown_sender"] == 1


@pytest.mark.parametrize("n_vehicles", [2, 3, 4, 8])
def test_packet_size_is_linear_in_the_team_and_fits_the_modem(n_vehicles: int) -> None:
    import tomllib

    from fleet.config import Config, _build

    data = tomllib.loads((REPO / "configs" / "two_vehicles.toml").read_text())
    data["vehicles"] = {
        f"v{i}": {
            "workspace": f"{50 + 200 * i},-60:{250 + 200 * i},-60:{250 + 200 * i},-310:{50 + 200 * i},-310",
            "start_east_m": 70.0 + 200 * i, "start_north_m": -30.0,
        }
        for i in range(n_vehicles)
    }
    slot = 10.0 if n_vehicles <= 2 else 15.0
    data["channel"].update({"tdma_slot_s": slot, "rate": 1 if n_vehicles <= 4 else 3, "loss_probability": 0.3})
    data["mission"]["max_duration_s"] = slot * n_vehicles * 3 + 1
    data["planner"]["gps_fix_interval_s"] = 1.0
    cfg = dataclasses.replace(_build(Config, data, ""), base_dir=str(REPO / "configs"))
    fleet = FleetRun(cfg)
    while not fleet.done:
        fleet.step()
    sizes = [b for r in fleet.runs for b in (r.core.coop.sent_bytes if r.core.coop else [])]
    assert len(sizes) >= 2 * n_vehicles
    budget = {2: 64, 3: 192, 4: 192, 8: 512}[n_vehicles]
    assert max(sizes) <= budget
    # Bounded by the schema's constant maximum whatever the time or the losses (optional parts: the
    # ranges, the fix); the bound is linear in N.
    from fleet.wire.packet import max_packet_bytes, min_packet_bytes

    assert min_packet_bytes(n_vehicles) <= min(sizes)
    assert max(sizes) <= max_packet_bytes(n_vehicles, with_fix=True)
    if n_vehicles == 2:
        assert max(sizes) <= 40 or max(sizes) == max_packet_bytes(2, with_fix=True) <= 64
    assert math.isclose(max_packet_bytes(8, with_fix=False) - max_packet_bytes(4, with_fix=False),
                        2 * (max_packet_bytes(4, with_fix=False) - max_packet_bytes(2, with_fix=False)), abs_tol=2)


def test_a_slot_is_due_once_at_the_first_keyframe_at_or_after_its_start() -> None:
    core = _fleet().by_name["auv1"].core  # auv1 owns the even slots of 10 s
    core.est_track_times = [0.0, 19.6, 20.4]  # keyframes off the slot grid, as a real vehicle's may be
    assert core.slot_due(20.4) == 2
    assert core.slot_due(20.4) is None
    core.est_track_times = [0.0, 20.4, 21.4]
    assert core.slot_due(21.4) is None  # slot 2 started before the previous keyframe: already handled
    core.est_track_times = [0.0, 39.9, 40.0]
    assert core.slot_due(40.0) == 4
