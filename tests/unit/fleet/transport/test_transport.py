"""The in-memory transport: Zenoh's matching semantics, deterministic FIFO delivery, liveliness, queries.

Opens no sockets (house style 15); the Zenoh configs are only built, never opened.
"""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError
from fleet.keys import FleetKeys
from fleet.transport import zenoh_config
from fleet.transport.memory import InMemoryBus, InMemoryTransport
from fleet.transport.port import (
    LatestState,
    TransportError,
    key_expr_intersects,
    validate_key,
    validate_key_expr,
)

# ------------------------------------------------------------------------------- key expressions

chunk = st.sampled_from(["a", "b", "tx", "*", "**"])
key_exprs = st.lists(chunk, min_size=1, max_size=5).map("/".join)


def _canonical(ke: str) -> bool:
    parts = ke.split("/")
    # Zenoh's canonical form: no "**/**", no "**/*" (written "*/**")
    return all(not (a == "**" and b in ("**", "*")) for a, b in itertools.pairwise(parts))


@settings(max_examples=400, deadline=None)
@given(key_exprs, key_exprs)
def test_intersection_matches_zenoh(a: str, b: str) -> None:
    if not (_canonical(a) and _canonical(b)):
        return
    assert key_expr_intersects(a, b) == zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


def test_fleet_wildcards_match_their_keys() -> None:
    k = FleetKeys("f1")
    assert key_expr_intersects(k.all_acoustic_tx, k.acoustic_tx("auv1"))
    assert not key_expr_intersects(k.all_acoustic_tx, k.acoustic_rx("auv1"))
    assert key_expr_intersects(k.all_alive, k.alive("agent", "auv1"))
    assert not key_expr_intersects(FleetKeys("f2").all_acoustic_tx, k.acoustic_tx("auv1"))


@pytest.mark.parametrize("bad", ["", "a//b", "/a", "a/", "a/b*", "a/$*", "a?b", "a#"])
def test_bad_key_expressions_are_refused(bad: str) -> None:
    with pytest.raises(ValueError):
        validate_key_expr(bad)


def test_publishing_to_a_wildcard_is_refused() -> None:
    t = InMemoryBus().transport()
    with pytest.raises(ValueError):
        validate_key("a/*")
    with pytest.raises(ValueError):
        t.publish("a/**", b"x", reliable=True)


# -------------------------------------------------------------------------------------- pub/sub


def test_publications_reach_matching_subscribers_in_subscription_order() -> None:
    bus = InMemoryBus()
    a, b = bus.transport("a"), bus.transport("b")
    seen: list[tuple[str, str, bytes]] = []
    b.subscribe("f/*/tx", lambda k, p: seen.append(("b-star", k, p)))
    a.subscribe("f/**", lambda k, p: seen.append(("a-all", k, p)))
    b.subscribe("f/v1/tx", lambda k, p: seen.append(("b-exact", k, p)))
    a.publish("f/v1/tx", b"1", reliable=True)
    a.publish("f/v2/rx", b"2", reliable=False)
    assert seen == [
        ("b-star", "f/v1/tx", b"1"),
        ("a-all", "f/v1/tx", b"1"),
        ("b-exact", "f/v1/tx", b"1"),
        ("a-all", "f/v2/rx", b"2"),
    ]


def test_a_callback_that_publishes_is_queued_not_recursed() -> None:
    bus = InMemoryBus()
    t = bus.transport()
    order: list[str] = []

    def first(key: str, payload: bytes) -> None:
        order.append(f"first:{payload.decode()}")
        if payload == b"1":
            t.publish("x/b", b"2", reliable=True)

    t.subscribe("x/**", first)
    t.subscribe("x/a", lambda k, p: order.append(f"second:{p.decode()}"))
    t.publish("x/a", b"1", reliable=True)
    # the nested publication is delivered after every subscriber saw the first one
    assert order == ["first:1", "second:1", "first:2"]


def test_delivery_is_deterministic() -> None:
    def run() -> list[tuple[str, bytes]]:
        bus = InMemoryBus()
        ts = [bus.transport(str(i)) for i in range(3)]
        out: list[tuple[str, bytes]] = []
        for i, t in enumerate(ts):
            t.subscribe(f"k/{i}/**", lambda k, p: out.append((k, p)))

            def echo(key: str, payload: bytes, t: InMemoryTransport = t) -> None:
                if payload:
                    t.publish("k/0/reply", payload, reliable=True)

            t.subscribe("k/*/echo", echo)
        rng = np.random.default_rng(3)
        for _ in range(50):
            i = int(rng.integers(3))
            ts[i].publish(f"k/{int(rng.integers(3))}/echo", bytes([int(rng.integers(256))]), reliable=True)
        return out

    assert run() == run()


def test_deferred_bus_delivers_on_pump() -> None:
    bus = InMemoryBus(deferred=True)
    t = bus.transport()
    got: list[bytes] = []
    t.subscribe("q", lambda k, p: got.append(p))
    t.publish("q", b"a", reliable=True)
    t.publish("q", b"b", reliable=True)
    assert got == [] and bus.queued == 2
    assert bus.pump() == 2
    assert got == [b"a", b"b"]


def test_closed_subscription_and_transport_receive_nothing() -> None:
    bus = InMemoryBus()
    a, b = bus.transport("a"), bus.transport("b")
    got: list[bytes] = []
    h = b.subscribe("k", lambda k, p: got.append(p))
    a.publish("k", b"1", reliable=True)
    h.close()
    h.close()  # idempotent
    a.publish("k", b"2", reliable=True)
    b.subscribe("k", lambda k, p: got.append(p))
    b.close()
    a.publish("k", b"3", reliable=True)
    assert got == [b"1"]
    with pytest.raises(TransportError):
        b.publish("k", b"4", reliable=True)


def test_a_raising_callback_does_not_stop_delivery(caplog: pytest.LogCaptureFixture) -> None:
    bus = InMemoryBus()
    t = bus.transport()
    got: list[bytes] = []

    def bad(key: str, payload: bytes) -> None:
        raise RuntimeError("boom")

    t.subscribe("k", bad)
    t.subscribe("k", lambda k, p: got.append(p))
    t.publish("k", b"1", reliable=True)
    assert got == [b"1"]
    assert "must only enqueue" in caplog.text


def test_publishers_on_many_threads_lose_nothing() -> None:
    bus = InMemoryBus()
    sink = bus.transport("sink")
    lock = threading.Lock()
    got: list[bytes] = []

    def on(key: str, payload: bytes) -> None:
        with lock:
            got.append(payload)

    sink.subscribe("t/**", on)

    def worker(i: int) -> None:
        t = bus.transport(str(i))
        for j in range(200):
            t.publish(f"t/{i}", f"{i}:{j}".encode(), reliable=True)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=10)
    bus.pump()
    assert len(got) == 800
    for i in range(4):  # per publisher, FIFO
        mine = [int(p.split(b":")[1]) for p in got if p.startswith(f"{i}:".encode())]
        assert mine == list(range(200))


# ------------------------------------------------------------------------------------ liveliness


def test_liveliness_reports_join_leave_and_history() -> None:
    bus = InMemoryBus()
    a, b, c = bus.transport("a"), bus.transport("b"), bus.transport("c")
    k = FleetKeys("f")
    events: list[tuple[str, str]] = []
    token_a = a.declare_liveliness(k.alive("agent", "a"))
    b.liveliness_subscribe(
        k.all_alive, lambda key: events.append(("join", key)), lambda key: events.append(("leave", key))
    )
    assert events == [("join", k.alive("agent", "a"))]  # history: already present
    c.declare_liveliness(k.alive("emulator", "emu"))
    token_a.close()
    c.close()  # closing the transport withdraws its tokens
    assert events == [
        ("join", k.alive("agent", "a")),
        ("join", k.alive("emulator", "emu")),
        ("leave", k.alive("agent", "a")),
        ("leave", k.alive("emulator", "emu")),
    ]


# -------------------------------------------------------------------------------------- queries


def test_latest_state_answers_get_with_the_newest_value() -> None:
    bus = InMemoryBus()
    agent, dash = bus.transport("agent"), bus.transport("dash")
    k = FleetKeys("f")
    state = LatestState(agent, k.state("v1", "status"))
    assert dash.get(k.all_state) == []
    state.update(k.state("v1", "status"), b"old")
    state.update(k.state("v1", "status"), b"new")
    assert dash.get(k.all_state) == [(k.state("v1", "status"), b"new")]
    assert dash.get(k.state("v2", "status")) == []
    with pytest.raises(ValueError):
        state.update(k.state("v1", "map"), b"x")
    state.close()
    assert dash.get(k.all_state) == []


def test_replies_outside_the_selector_are_dropped() -> None:
    bus = InMemoryBus()
    t = bus.transport()
    t.declare_queryable("a/**", lambda sel: [("a/x", b"1"), ("b/y", b"2")])
    assert t.get("a/*") == [("a/x", b"1")]


# ----------------------------------------------------------------------------------- zenoh config


def test_every_zenoh_setting_is_accepted_by_zenoh() -> None:
    k = FleetKeys("f")
    ep = "tcp/127.0.0.1:7999"
    for settings_ in (
        zenoh_config.router_settings(listen=ep, keys=k, vehicles=["a", "b"], shared_memory=False),
        zenoh_config.agent_settings(vehicle="a", router=ep, shared_memory=False, lease_ms=3000),
        zenoh_config.shore_settings(router=ep, name="sim"),
        zenoh_config.tool_settings(router=ep),
    ):
        cfg = zenoh_config.build(settings_)
        for path, value in settings_.items():
            if path in ("gateway", "access_control", "connect/retry"):
                continue  # Zenoh fills in defaults of sub-objects
            assert json.loads(cfg.get_json(path)) == value, path


def test_agent_topology_settings() -> None:
    s = zenoh_config.agent_settings(vehicle="auv1", router="tcp/127.0.0.9:7447", shared_memory=False)
    assert s["mode"] == "peer"
    assert s["region_name"] == "vehicle-auv1"
    assert s["listen/endpoints"] == []
    assert s["scouting/multicast/enabled"] is False
    assert s["scouting/gossip/enabled"] is False
    assert s["scouting/delay"] == 0
    assert s["connect/exit_on_failure"] is False
    assert s["connect/timeout_ms"] == -1
    assert s["transport/shared_memory/enabled"] is False


def test_router_lists_one_south_region_per_vehicle_and_denies_relaying_tx() -> None:
    k = FleetKeys("f")
    s = zenoh_config.router_settings(listen="tcp/0.0.0.0:7447", keys=k, vehicles=["a", "b"])
    south = s["gateway"]["south"]
    assert [e["filters"][0].get("region_names") for e in south] == [
        ["vehicle-a"],
        ["vehicle-b"],
        ["shore-dashboard"],
        ["shore-sim"],
        ["shore-recorder"],
        None,
    ]
    assert south[-1]["filters"][0]["modes"] == ["client"]
    rules = {r["id"]: r for r in s["access_control"]["rules"]}
    assert rules["acoustic_tx_stays_in_emulator"]["key_exprs"] == [k.all_acoustic_tx]
    assert rules["acoustic_tx_stays_in_emulator"]["flows"] == ["egress"]
    owned = rules["only_emulator_publishes_arrivals_and_events"]["key_exprs"]
    assert k.acoustic_rx("a") in owned and k.emulator_events in owned and k.faults_applied in owned


@pytest.mark.parametrize(
    "kwargs",
    [
        {"vehicles": []},
        {"vehicles": ["a", "a"]},
        {"vehicles": ["a/b"]},
        {"vehicles": ["a"], "listen": "localhost:7447"},
        {"vehicles": ["a"], "lease_ms": 10},
    ],
)
def test_bad_router_settings_are_config_errors(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {"listen": "tcp/0.0.0.0:7447", "keys": FleetKeys("f"), **kwargs}
    with pytest.raises((ConfigError, ValueError)):
        zenoh_config.router_settings(**args)  # type: ignore[arg-type]


def test_every_mutual_tls_setting_is_accepted_by_zenoh(tmp_path: Path) -> None:
    from fleet.certificate_authority import issue_fleet_credentials
    from fleet.credentials import load_credentials

    issue_fleet_credentials(tmp_path, ["a", "emulator", "sim", "operator"])
    k, ep = FleetKeys("f"), "tls/127.0.0.1:7999"
    security = zenoh_config.RouterSecurity(credentials=load_credentials(tmp_path, "emulator"))
    router = zenoh_config.router_settings(listen=ep, keys=k, vehicles=["a"], shared_memory=False, security=security)
    assert router["transport/link/tls/enable_mtls"] is True
    assert router["transport/link/tls/listen_certificate"] == str(tmp_path.resolve() / "emulator.pem")
    assert router["access_control"]["default_permission"] == "deny"
    for settings_ in (
        router,
        zenoh_config.agent_settings(vehicle="a", router=ep, credentials=load_credentials(tmp_path, "a")),
        zenoh_config.shore_settings(router=ep, name="sim", credentials=load_credentials(tmp_path, "sim")),
        zenoh_config.tool_settings(router=ep, credentials=load_credentials(tmp_path, "operator")),
    ):
        cfg = zenoh_config.build(settings_)
        for path, value in settings_.items():
            if path.startswith("transport/link/tls/") and path != "transport/link/tls/enable_mtls":
                continue  # file paths and flags Zenoh keeps, reads at open
            if path in ("gateway", "access_control", "connect/retry"):
                continue
            assert json.loads(cfg.get_json(path)) == value, path


def test_tls_endpoints_and_credentials_go_together(tmp_path: Path) -> None:
    from fleet.certificate_authority import issue_fleet_credentials
    from fleet.credentials import load_credentials

    issue_fleet_credentials(tmp_path, ["a"])
    with pytest.raises(ConfigError, match="is TLS, which needs credentials"):
        zenoh_config.agent_settings(vehicle="a", router="tls/127.0.0.1:7447")
    with pytest.raises(ConfigError, match="must be tls/HOST:PORT with mutual TLS"):
        zenoh_config.agent_settings(vehicle="a", router="tcp/127.0.0.1:7447", credentials=load_credentials(tmp_path, "a"))
