"""The router's access-control log, parsed from lines as Zenoh 1.10.2 writes them (no sockets, no zenoh.open)."""

from __future__ import annotations

from fleet.transport.access_log import REPEAT_S, AccessLog

Z1 = "c24cb6a0c24cb6a0c24cb6a0c24cb6a0"
Z2 = "589844cd589844cd589844cd589844cd"
ACL = "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m\x1b[2m:\x1b[0m"


def rust(level: str, thread: str, body: str, target: str = ACL) -> str:
    return f"\x1b[2m2026-12-22T03:35:31.655681Z\x1b[0m \x1b[35m{level}\x1b[0m  rx-1 ThreadId({thread}) {target} {body}"


def decision(zid: str, verdict: str, action: str, flow: str, key: str, cn: str | None = "auv1") -> str:
    subject = f" on Interface(lo)+CertCommonName({cn})+Transport(Tls)+{zid}" if cn else ""
    return f"{zid}{subject} is {verdict} to {action} ({flow}) on {key}"


def make() -> AccessLog:
    return AccessLog(stamp=lambda: "STAMP")


def test_an_ingress_denial_is_logged_once_with_its_identity_and_counted() -> None:
    log = make()
    first = log.feed(rust("TRACE", "14", decision(Z1, "unauthorized", "Put", "ingress", "fleet/x/emulator/faults/set")))
    again = log.feed(rust("TRACE", "13", "Using cached result: " + decision(Z1, "unauthorized", "Put", "ingress",
                                                                           "fleet/x/emulator/faults/set", cn=None)))
    assert first == "STAMP access denied: auv1 may not Put on fleet/x/emulator/faults/set"
    assert again is None
    s = log.summary()
    assert s["denied"] == {"auv1: Put on fleet/x/emulator/faults/set": 2} and s["denied_total"] == 2


def test_a_cached_decision_names_the_identity_seen_before() -> None:
    log = make()
    log.feed(rust("TRACE", "14", decision(Z1, "authorized", "Put", "ingress", "fleet/x/vehicle/auv1/acoustic/tx")))
    out = log.feed(rust("TRACE", "14", "Using cached result: " + decision(
        Z1, "unauthorized", "Put", "ingress", "fleet/x/vehicle/auv1/acoustic/rx", cn=None)))
    assert out == "STAMP access denied: auv1 may not Put on fleet/x/vehicle/auv1/acoustic/rx"
    assert log.summary()["allowed"] == 1


def test_egress_denials_are_filtering_not_attempts() -> None:
    log = make()
    out = log.feed(rust("TRACE", "14", decision(Z2, "unauthorized", "Put", "egress", "fleet/x/vehicle/auv1/acoustic/tx",
                                                cn="recorder")))
    assert out is None
    s = log.summary()
    assert s["denied_total"] == 0 and s["filtered"] == {"recorder: Put on fleet/x/vehicle/auv1/acoustic/tx": 1}


def test_permissions_worked_out_for_a_declared_key_expression_are_not_messages() -> None:
    log = make()
    assert log.feed(rust("TRACE", "14", "ACL (ingress): caching permissions for `fleet/x/vehicle` ...")) is None
    for action in ("Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
                   "Declare/Undeclare Liveliness Token", "Declare Liveliness Subscriber", "Liveliness Query"):
        assert log.feed(rust("TRACE", "14", decision(Z1, "unauthorized", action, "ingress", "fleet/x/vehicle"))) is None
    assert log.summary()["denied_total"] == 0
    # the next decision on that thread is a message again
    assert log.feed(rust("TRACE", "14", decision(Z1, "unauthorized", "Put", "ingress", "fleet/x/vehicle"))) is not None


def test_a_session_with_no_identity_of_the_fleet_is_logged_once() -> None:
    log = make()
    line = rust("INFO", "6", f"{Z2} did not match any configured ACL subject. Default permission `Deny` will be applied")
    assert log.feed(line) == f"STAMP access: session {Z2[:8]} has no identity of this fleet: all it sends is denied"
    assert log.feed(line) is None
    assert log.summary()["unknown_sessions"] == 1


def test_zenoh_warnings_are_stamped_without_the_misleading_hint_and_not_repeated() -> None:
    log = make()
    warn = rust("WARN", "5", "peer sent no certificates. Hint: increase the system open file limit.",
                target="zenoh_link_tls::unicast:")
    assert log.feed(warn) == "STAMP zenoh WARN zenoh_link_tls::unicast: peer sent no certificates."
    assert log.feed(warn) is None  # within REPEAT_S
    assert REPEAT_S > 0


def test_the_processs_own_lines_and_other_zenoh_levels() -> None:
    log = make()
    own = "2026-12-22T03:50:01.123Z mission=+12.3s emulator: router on tls/127.0.0.1:7447"
    assert log.feed(own) == own
    assert log.feed(rust("DEBUG", "3", "something", target="zenoh::net::runtime:")) is None
