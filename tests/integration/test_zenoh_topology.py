"""Real Zenoh 1.10.2 on 127.0.0.1: the fleet's topology sends every inter-vehicle byte through the emulator.

Each test opens its own router on a free port, closes every session in ``finally`` (an ``ExitStack``),
and waits on events with timeouts; the only sleeps are short settling waits before asserting that
something did *not* arrive. Every session is mutual TLS with its own identity, as the fleet runs by
default (one CA for the module; the control of the naive layout alone is plain TCP).
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from channel_emulator.channel_model import ChannelModel, ChannelParams
from channel_emulator.loss_models import NO_LOSS
from channel_emulator.runtime.router import ChannelRouter, RouterSettings
from fleet.clock import ScaledClock
from fleet.credentials import Credentials, load_credentials
from fleet.keys import FleetKeys
from fleet.transport import zenoh_config
from fleet.transport.port import TransportError
from fleet.transport.tls import listen_tls
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import decode, encode
from fleet.wire.messages import AcousticRx, AcousticTx, FaultCommand, FaultsApplied, PacketEvent, TxReport
from tests.integration.fleet_processes import make_credentials

KEYS = FleetKeys("itest")
VEHICLES = ("a", "b")
TIMEOUT_S = 15.0
SETTLE_S = 0.5


_CREDS: dict[str, Path] = {}


@pytest.fixture(scope="module", autouse=True)
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    _CREDS["dir"] = make_credentials(tmp_path_factory.mktemp("credentials"), vehicles=VEHICLES, extra=("zz",))
    yield _CREDS["dir"]
    _CREDS.clear()


def identity(name: str) -> Credentials:
    return load_credentials(_CREDS["dir"], name)


def security() -> zenoh_config.RouterSecurity:
    return zenoh_config.RouterSecurity(credentials=identity("emulator"))


def free_endpoint(scheme: str = "tls") -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"{scheme}/127.0.0.1:{s.getsockname()[1]}"


class Inbox:
    """Thread-safe record of callbacks, with waits bounded in time."""

    def __init__(self) -> None:
        self._cond = threading.Condition()  # guards items
        self.items: list[Any] = []

    def add(self, *item: Any) -> None:
        with self._cond:
            self.items.append(item if len(item) > 1 else item[0])
            self._cond.notify_all()

    def wait_for(self, pred: Callable[[list[Any]], bool], timeout_s: float = TIMEOUT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: pred(self.items), timeout_s)

    def snapshot(self) -> list[Any]:
        with self._cond:
            return list(self.items)


def keep_publishing(
    publish: Callable[[int], None], until: Callable[[], bool], timeout_s: float = TIMEOUT_S
) -> bool:
    """Publish every 50 ms until ``until()`` holds (the route may take a moment to be set up)."""
    stop = threading.Event()
    deadline = time.monotonic() + timeout_s
    i = 0
    while time.monotonic() < deadline:
        publish(i)
        i += 1
        if until():
            return True
        stop.wait(0.05)
    return until()


def router_transport(ep: str) -> ZenohTransport:
    cfg = zenoh_config.router_config(listen=ep, keys=KEYS, vehicles=VEHICLES, shared_memory=False, security=security())
    return ZenohTransport(cfg, name="router")


def agent_transport(name: str, ep: str) -> ZenohTransport:
    cfg = zenoh_config.agent_config(vehicle=name, router=ep, shared_memory=False, credentials=identity(name))
    return ZenohTransport(cfg, name=name)


@pytest.fixture
def stack() -> Iterator[contextlib.ExitStack]:
    with contextlib.ExitStack() as s:
        yield s


def test_agent_transmission_reaches_the_router(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    router = stack.enter_context(router_transport(ep))
    a = stack.enter_context(agent_transport("a", ep))
    got = Inbox()
    router.subscribe(KEYS.all_acoustic_tx, got.add)
    ok = keep_publishing(
        lambda i: a.publish(KEYS.acoustic_tx("a"), f"tx{i}".encode(), reliable=True),
        lambda: bool(got.snapshot()),
    )
    assert ok, "the router never received agent a's transmission"
    key, payload = got.snapshot()[0]
    assert key == KEYS.acoustic_tx("a") and payload.startswith(b"tx")
    assert len(a.session.info.routers_zid()) == 1 and a.session.info.peers_zid() == []


def test_agents_hear_each_other_only_through_the_emulator(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    router = stack.enter_context(router_transport(ep))
    a = stack.enter_context(agent_transport("a", ep))
    b = stack.enter_context(agent_transport("b", ep))
    at_router, eavesdrop, b_rx = Inbox(), Inbox(), Inbox()
    b.subscribe(KEYS.acoustic_tx("a"), eavesdrop.add)  # b listens to a directly
    b.subscribe(KEYS.acoustic_rx("b"), b_rx.add)

    def relay(key: str, payload: bytes) -> None:  # the emulator's job, reduced to a relay
        at_router.add(key, payload)
        router.publish(KEYS.acoustic_rx("b"), b"via-emulator:" + payload, reliable=True)

    router.subscribe(KEYS.all_acoustic_tx, relay)

    def publish(i: int) -> None:
        a.publish(KEYS.acoustic_tx("a"), f"tx{i}".encode(), reliable=True)
        a.publish(KEYS.acoustic_rx("b"), f"forged{i}".encode(), reliable=True)  # a bypass attempt

    ok = keep_publishing(publish, lambda: len(b_rx.snapshot()) >= 3)
    assert ok, "b never received what the emulator republished"
    for i in range(20):  # routes are established now: more traffic, then let it settle
        publish(1000 + i)
    assert at_router.wait_for(lambda items: any(p == b"tx1019" for _, p in items))
    assert b_rx.wait_for(lambda items: any(p == b"via-emulator:tx1019" for _, p in items))
    time.sleep(SETTLE_S)
    assert eavesdrop.snapshot() == [], "b received a's transmission without the emulator"
    assert all(p.startswith(b"via-emulator:") for _, p in b_rx.snapshot()), "a forged an arrival at b"
    for t in (a, b):
        assert t.session.info.peers_zid() == [] and len(t.session.info.routers_zid()) == 1


def test_the_check_detects_a_bypass_in_the_naive_layout(stack: contextlib.ExitStack) -> None:
    """Control: plain peers (gossip on, listening) around a plain router do reach each other directly."""
    ep = free_endpoint("tcp")
    plain = {
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "transport/shared_memory/enabled": False,
    }
    stack.enter_context(
        ZenohTransport(
            zenoh_config.build({**plain, "mode": "router", "listen/endpoints": [ep]}), name="router"
        )
    )
    peer = {**plain, "mode": "peer", "connect/endpoints": [ep], "listen/endpoints": ["tcp/127.0.0.1:0"]}
    a = stack.enter_context(ZenohTransport(zenoh_config.build(peer), name="a"))
    b = stack.enter_context(ZenohTransport(zenoh_config.build(peer), name="b"))
    eavesdrop = Inbox()
    b.subscribe(KEYS.acoustic_tx("a"), eavesdrop.add)
    ok = keep_publishing(
        lambda i: a.publish(KEYS.acoustic_tx("a"), b"x", reliable=True), lambda: bool(eavesdrop.snapshot())
    )
    assert ok, "control failed: in the naive layout b should hear a directly"
    assert b.session.info.peers_zid() != []


def dashboard_transport(ep: str) -> ZenohTransport:
    cfg = zenoh_config.shore_config(router=ep, name="dashboard", shared_memory=False, credentials=identity("dashboard"))
    return ZenohTransport(cfg, name="dashboard")


def test_liveliness_reports_an_agent_joining_and_leaving(stack: contextlib.ExitStack) -> None:
    """The dashboard (an identity allowed to watch who is up) sees an agent join and leave."""
    ep = free_endpoint()
    stack.enter_context(router_transport(ep))
    b = stack.enter_context(dashboard_transport(ep))
    joined, left = Inbox(), Inbox()
    b.liveliness_subscribe(KEYS.all_alive, joined.add, left.add)
    a = agent_transport("a", ep)
    try:
        a.start()
        a.declare_liveliness(KEYS.alive("agent", "a"))
        assert joined.wait_for(lambda items: KEYS.alive("agent", "a") in items), "b never saw a join"
    finally:
        a.close()
    assert left.wait_for(lambda items: KEYS.alive("agent", "a") in items), "b never saw a leave"


def test_an_agent_started_before_the_router_keeps_running_and_joins(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    a = stack.enter_context(agent_transport("a", ep))  # no router yet: opens anyway
    a.declare_liveliness(KEYS.alive("agent", "a"))
    errors: list[BaseException] = []

    def survey_while_alone() -> None:
        try:
            for i in range(200):
                a.publish(KEYS.acoustic_tx("a"), f"alone{i}".encode(), reliable=True)
                a.publish(KEYS.telemetry("a", "status"), b"s", reliable=False)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    worker = threading.Thread(target=survey_while_alone)
    worker.start()
    worker.join(timeout=5.0)
    assert not worker.is_alive(), "publishing blocked without a router"
    assert errors == []
    assert a.session.info.routers_zid() == []

    router = stack.enter_context(router_transport(ep))
    got, alive = Inbox(), Inbox()
    router.subscribe(KEYS.all_acoustic_tx, got.add)
    router.liveliness_subscribe(KEYS.all_alive, alive.add, lambda k: None)
    ok = keep_publishing(
        lambda i: a.publish(KEYS.acoustic_tx("a"), f"joined{i}".encode(), reliable=True),
        lambda: bool(got.snapshot()),
    )
    assert ok, "the agent never reached the router once it started"
    assert alive.wait_for(lambda items: KEYS.alive("agent", "a") in items)
    assert len(a.session.info.routers_zid()) == 1


def test_the_emulator_delivers_over_zenoh(stack: contextlib.ExitStack, tmp_path: Any) -> None:
    ep = free_endpoint()
    params = ChannelParams(range_sigma_m=0.0, loss=NO_LOSS)
    router = ChannelRouter(
        model=ChannelModel(params, np.random.default_rng(1)),
        vehicles=VEHICLES,
        clock=ScaledClock(scale=20.0),
        keys=KEYS,
        listen=ep,
        settings=RouterSettings(shared_memory=False, initial_positions={"a": (0.0, 0.0, 5.0), "b": (1500.0, 0.0, 5.0)},
                                summary_path=tmp_path / "traffic.json", security=security()),
    )
    stack.callback(router.close)
    router.start()
    a = stack.enter_context(agent_transport("a", ep))
    b = stack.enter_context(agent_transport("b", ep))
    reports, b_rx, eavesdrop, events = Inbox(), Inbox(), Inbox(), Inbox()
    a.subscribe(KEYS.acoustic_rx("a"), lambda k, p: reports.add(decode(p)))
    b.subscribe(KEYS.acoustic_rx("b"), lambda k, p: b_rx.add(decode(p)))
    b.subscribe(KEYS.acoustic_tx("a"), eavesdrop.add)
    dash = stack.enter_context(dashboard_transport(ep))  # packet events carry true ranges: shoreside only
    dash.subscribe(KEYS.emulator_events, lambda k, p: events.add(decode(p, PacketEvent)))
    payload = bytes(range(24))

    def transmit(i: int) -> None:
        msg = AcousticTx(payload=payload, seq=i)
        a.publish(KEYS.acoustic_tx("a"), encode(msg), reliable=True)

    stop = threading.Event()
    deadline = time.monotonic() + TIMEOUT_S
    i = 0
    while not reports.snapshot() and time.monotonic() < deadline:
        transmit(i)
        i += 1
        stop.wait(0.2)  # 4 mission s apart: the modem is never busy
    assert reports.snapshot(), "the emulator never answered agent a"
    report = reports.snapshot()[0]
    assert isinstance(report, TxReport) and report.accepted and report.receivers == ("b",)
    assert b_rx.wait_for(
        lambda items: any(isinstance(m, AcousticRx) and m.packet_id == report.packet_id for m in items)
    ), "b never received a's packet through the emulator"
    rx = next(m for m in b_rx.snapshot() if m.packet_id == report.packet_id)
    assert rx.fate == "delivered" and rx.payload == payload and rx.sender == "a"
    assert 1500.0 * (rx.arrival_time_s - rx.send_time_s - rx.airtime_s) == pytest.approx(1500.0)
    assert events.wait_for(
        lambda items: any(e.kind == "rx" and e.packet_id == report.packet_id for e in items)
    )
    time.sleep(SETTLE_S)
    assert eavesdrop.snapshot() == []
    summary = router.close()
    assert summary["traffic"]["transmitted"] >= 1 and summary["traffic"]["delivered"] >= 1
    assert (tmp_path / "traffic.json").exists()


def test_a_tool_sets_faults_and_reads_them_back(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    router = ChannelRouter(
        model=ChannelModel(ChannelParams(), np.random.default_rng(1)),
        vehicles=VEHICLES,
        clock=ScaledClock(scale=10.0),
        keys=KEYS,
        listen=ep,
        settings=RouterSettings(shared_memory=False, security=security()),
    )
    stack.callback(router.close)
    router.start()
    tool = stack.enter_context(
        ZenohTransport(zenoh_config.tool_config(router=ep, shared_memory=False, credentials=identity("operator")),
                       name="tool")
    )
    answers = Inbox()
    tool.subscribe(KEYS.faults_applied, lambda k, p: answers.add(decode(p, FaultsApplied)))
    cmd = encode(FaultCommand(request_id="t1", loss_model="bernoulli", loss_probability=1.0))
    ok = keep_publishing(
        lambda i: tool.publish(KEYS.faults_set, cmd, reliable=True), lambda: bool(answers.snapshot())
    )
    assert ok, "the emulator never answered the fault command"
    applied = answers.snapshot()[0]
    assert applied.ok and applied.request_id == "t1"
    ((key, data),) = tool.get(KEYS.faults_applied, timeout_s=5.0)
    assert key == KEYS.faults_applied and decode(data, FaultsApplied).active == applied.active


def test_a_tool_without_a_router_fails_fast() -> None:
    cfg = zenoh_config.tool_config(router=free_endpoint(), timeout_ms=300, shared_memory=False,
                                   credentials=identity("operator"))
    with pytest.raises(TransportError):
        ZenohTransport(cfg, name="tool").start()


def test_shoreside_peers_get_telemetry_and_reach_the_router(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    router = stack.enter_context(router_transport(ep))
    a = stack.enter_context(agent_transport("a", ep))
    dash = stack.enter_context(dashboard_transport(ep))
    sim = stack.enter_context(
        ZenohTransport(zenoh_config.shore_config(router=ep, name="sim", shared_memory=False, credentials=identity("sim")),
                       name="sim")
    )
    telemetry, dash_truth, router_truth, tx_seen = Inbox(), Inbox(), Inbox(), Inbox()
    dash.subscribe(KEYS.all_telemetry, telemetry.add)
    dash.subscribe(KEYS.all_truth, dash_truth.add)  # shore peers of different regions hear each other
    dash.subscribe(KEYS.all_acoustic_tx, tx_seen.add)
    router.subscribe(KEYS.all_truth, router_truth.add)

    def publish(i: int) -> None:
        a.publish(KEYS.telemetry("a", "status"), b"status", reliable=False)
        a.publish(KEYS.acoustic_tx("a"), b"tx", reliable=True)
        sim.publish(KEYS.truth("a"), b"truth", reliable=False)

    ok = keep_publishing(
        publish, lambda: bool(telemetry.snapshot() and dash_truth.snapshot() and router_truth.snapshot())
    )
    assert ok, "telemetry or truth did not get through the router"
    time.sleep(SETTLE_S)
    assert tx_seen.snapshot() == [], "the dashboard must see packet events, never raw transmissions"


def test_a_listening_peer_could_be_reached_directly(stack: contextlib.ExitStack) -> None:
    """Why agents listen nowhere: regions alone do not stop a peer that dials another peer's endpoint (its
    certificate from the same CA is all the other needs; the router's access control never sees that link)."""
    ep, a_ep = free_endpoint(), free_endpoint()
    stack.enter_context(router_transport(ep))
    a_settings = {
        **zenoh_config.agent_settings(vehicle="a", router=ep, shared_memory=False, credentials=identity("a")),
        **listen_tls(identity("a")),
        "listen/endpoints": [a_ep],
    }
    a = stack.enter_context(ZenohTransport(zenoh_config.build(a_settings), name="a"))
    b_settings = zenoh_config.agent_settings(vehicle="b", router=[ep, a_ep], shared_memory=False,
                                             credentials=identity("b"))
    b = stack.enter_context(ZenohTransport(zenoh_config.build(b_settings), name="b"))
    eavesdrop = Inbox()
    b.subscribe(KEYS.acoustic_tx("a"), eavesdrop.add)
    ok = keep_publishing(
        lambda i: a.publish(KEYS.acoustic_tx("a"), b"x", reliable=True), lambda: bool(eavesdrop.snapshot())
    )
    assert ok and b.session.info.peers_zid() != []


def test_a_vehicle_the_router_does_not_list_is_never_connected(stack: contextlib.ExitStack) -> None:
    ep = free_endpoint()
    router = stack.enter_context(router_transport(ep))  # lists a and b
    stranger = stack.enter_context(agent_transport("zz", ep))
    a = stack.enter_context(agent_transport("a", ep))
    got = Inbox()
    router.subscribe(KEYS.all_acoustic_tx, got.add)

    def publish(i: int) -> None:
        stranger.publish(KEYS.acoustic_tx("zz"), b"stranger", reliable=True)
        a.publish(KEYS.acoustic_tx("a"), b"member", reliable=True)

    assert keep_publishing(publish, lambda: bool(got.snapshot()))
    time.sleep(SETTLE_S)
    assert {p for _, p in got.snapshot()} == {b"member"}
    assert stranger.session.info.routers_zid() == [] and not stranger.router_connected()


def test_a_client_agent_could_not_start_before_its_router() -> None:
    """Why agents are not clients: in 1.10.2 a client's open fails without a router, even told not to exit."""
    settings = {
        **zenoh_config.tool_settings(router=free_endpoint(), timeout_ms=300, shared_memory=False,
                                     credentials=identity("a")),
        "connect/exit_on_failure": False,
    }
    with pytest.raises(TransportError):
        ZenohTransport(zenoh_config.build(settings), name="client-agent").start()
