"""The router's policy, read as Zenoh 1.10.2 reads it: who may do what, by certificate common name.

:func:`decide` evaluates a policy the way the router does (measured, see
:mod:`fleet.transport.access_control`): the subjects a session's common name matches; within one subject
a matching deny beats any allow; across subjects an allow wins; no subject: the default permission. A
rule matches when one of its key expressions *includes* the message's (puts and replies carry concrete
keys, declarations and queries their key expression as declared). The real router is checked against
the same table in ``tests/integration/test_zenoh_security.py``.
"""

from __future__ import annotations

from typing import Any

import pytest

from fleet.errors import ConfigError
from fleet.keys import FleetKeys
from fleet.transport.access_control import fleet_policy, remote_policy

K = FleetKeys("x")
VEHICLES = ("auv1", "auv2")
POLICY = fleet_policy(K, VEHICLES, ("operator",))
IDENTITIES = ("auv1", "auv2", "emulator", "sim", "dashboard", "recorder", "operator", "stranger")


def includes(rule: list[str], expr: list[str]) -> bool:
    """Whether key expression ``rule`` includes ``expr`` (both split in chunks)."""
    if not rule:
        return not expr
    if rule[0] == "**":
        return includes(rule[1:], expr) or (bool(expr) and includes(rule, expr[1:]))
    if not expr or expr[0] == "**":
        return False
    if rule[0] == "*":
        return includes(rule[1:], expr[1:])
    return rule[0] == expr[0] and includes(rule[1:], expr[1:])


def decide(policy: dict[str, Any], cn: str, flow: str, message: str, key: str) -> bool:
    subjects = {s["id"] for s in policy["subjects"] if cn in s.get("cert_common_names", [])}
    if not subjects:
        return policy["default_permission"] == "allow"
    rules = {r["id"]: r for r in policy["rules"]}
    for subject in subjects:
        matching = [rules[rid] for p in policy["policies"] if subject in p["subjects"] for rid in p["rules"]
                    if flow in rules[rid]["flows"] and message in rules[rid]["messages"]
                    and any(includes(k.split("/"), key.split("/")) for k in rules[rid]["key_exprs"])]
        if matching and all(r["permission"] == "allow" for r in matching):
            return True
    return False


def who_may(flow: str, message: str, key: str, policy: dict[str, Any] = POLICY) -> set[str]:
    return {cn for cn in IDENTITIES if decide(policy, cn, flow, message, key)}


def test_the_key_expression_inclusion_is_zenohs() -> None:
    assert includes("a/*/c".split("/"), "a/b/c".split("/"))
    assert includes("a/**".split("/"), "a/*/c".split("/"))
    assert not includes("a/b/*".split("/"), "a/*/*".split("/"))
    assert not includes("a/*".split("/"), "a/**".split("/"))
    assert includes(["**"], "a/**".split("/"))


def test_a_vehicle_publishes_only_its_own_transmissions_telemetry_and_setpoints() -> None:
    assert who_may("ingress", "put", K.acoustic_tx("auv1")) == {"auv1"}
    for topic in ("map", "graph", "plan", "status"):
        assert who_may("ingress", "put", K.telemetry("auv2", topic)) == {"auv2"}
    assert who_may("ingress", "put", K.setpoint("auv1")) == {"auv1"}
    assert who_may("ingress", "declare_queryable", K.vehicle_state("auv1")) == {"auv1"}
    assert who_may("ingress", "liveliness_token", K.alive("agent", "auv1")) == {"auv1"}


def test_only_the_emulator_publishes_arrivals_events_and_applied_faults() -> None:
    """The emulator is the router's own session, never checked on the way in: no remote may publish these."""
    for key in (K.acoustic_rx("auv1"), K.acoustic_rx("auv2"), K.emulator_events, K.faults_applied):
        assert who_may("ingress", "put", key) == set(), key
    assert who_may("ingress", "declare_queryable", K.clock) == set()
    assert who_may("ingress", "liveliness_token", K.alive("emulator", "emulator")) == set()


def test_only_an_operator_publishes_fault_commands() -> None:
    assert who_may("ingress", "put", K.faults_set) == {"operator"}


def test_only_the_simulator_publishes_keyframes_and_truth_and_serves_their_history() -> None:
    assert who_may("ingress", "put", K.sim_frames("auv1")) == {"sim"}
    assert who_may("ingress", "put", K.truth("auv2")) == {"sim"}
    assert who_may("ingress", "declare_queryable", K.sim_history_expr("auv1")) == {"sim"}


def test_a_vehicle_reads_only_its_own_arrivals_and_keyframes_and_the_shared_state() -> None:
    assert who_may("ingress", "declare_subscriber", K.acoustic_rx("auv1")) == {"auv1", "recorder"}
    assert who_may("egress", "put", K.acoustic_rx("auv1")) == {"auv1", "recorder"}
    assert who_may("egress", "put", K.sim_frames("auv2")) == {"auv2", "recorder"}
    assert who_may("ingress", "query", K.sim_history("auv1", 5)) == {"auv1"}
    assert "auv1" in who_may("egress", "put", K.faults_applied)
    assert "auv1" in who_may("egress", "reply", K.clock)
    for cn in VEHICLES:  # nobody's transmissions, truth, events, other vehicles' telemetry, the whole fleet
        assert not decide(POLICY, cn, "ingress", "declare_subscriber", K.all_acoustic_tx)
        assert not decide(POLICY, cn, "ingress", "declare_subscriber", K.everything)
        assert not decide(POLICY, cn, "egress", "put", K.truth(cn))
        assert not decide(POLICY, cn, "egress", "put", K.emulator_events)
        assert not decide(POLICY, cn, "egress", "put", K.telemetry("auv2" if cn == "auv1" else "auv1", "status"))


def test_truth_and_packet_events_reach_shoreside_identities_only() -> None:
    """The emulator reads truth in the router's own session; among remotes, the dashboard and recorder."""
    assert who_may("egress", "put", K.truth("auv1")) == {"dashboard", "recorder"}
    assert who_may("egress", "put", K.emulator_events) == {"dashboard", "recorder"}


def test_no_remote_is_ever_sent_a_transmission() -> None:
    assert who_may("egress", "put", K.acoustic_tx("auv1")) == set()


def test_the_recorder_reads_everything_but_raw_transmissions_and_publishes_nothing() -> None:
    assert decide(POLICY, "recorder", "ingress", "declare_subscriber", K.everything)
    for key in (K.acoustic_rx("auv1"), K.truth("auv1"), K.telemetry("auv2", "map"), K.sim_frames("auv1"),
                K.setpoint("auv1"), K.emulator_events, K.faults_set, K.faults_applied):
        assert decide(POLICY, "recorder", "egress", "put", key), key
    assert not decide(POLICY, "recorder", "egress", "put", K.acoustic_tx("auv2"))
    for key in (K.acoustic_tx("auv1"), K.faults_set, K.telemetry("auv1", "status"), K.everything):
        assert not decide(POLICY, "recorder", "ingress", "put", key)


def test_the_dashboard_publishes_nothing_and_watches_the_fleet() -> None:
    for key in (K.faults_set, K.acoustic_tx("auv1"), K.setpoint("auv1")):
        assert not decide(POLICY, "dashboard", "ingress", "put", key)
    assert decide(POLICY, "dashboard", "ingress", "query", K.all_state)
    assert who_may("egress", "query", K.all_state) == {"auv1", "auv2"}  # the asker's selector reaches them
    assert decide(POLICY, "dashboard", "ingress", "declare_liveliness_subscriber", K.all_alive)
    assert decide(POLICY, "dashboard", "egress", "liveliness_token", K.alive("agent", "auv1"))
    # The simulator watches the agents (a vehicle whose agent is gone drifts), and nobody else's tokens.
    assert decide(POLICY, "sim", "ingress", "declare_liveliness_subscriber", K.alive_expr("agent"))
    assert decide(POLICY, "sim", "egress", "liveliness_token", K.alive("agent", "auv2"))
    assert not decide(POLICY, "sim", "ingress", "declare_liveliness_subscriber", K.all_alive)


def test_every_publisher_learns_the_subscriptions() -> None:
    """Without egress declare_subscriber over the subscribers' key expressions a peer stops sending (measured)."""
    for cn in ("auv1", "auv2", "sim", "operator"):
        for sub in (K.all_acoustic_tx, K.all_telemetry, K.everything, K.all_setpoints, K.faults_set):
            assert decide(POLICY, cn, "egress", "declare_subscriber", sub), (cn, sub)


def test_a_stranger_and_a_revoked_identity_may_do_nothing() -> None:
    revoked = fleet_policy(K, VEHICLES, ("operator",), revoked=("auv2",))
    for key in (K.acoustic_tx("auv2"), K.telemetry("auv2", "status"), K.everything):
        assert not decide(revoked, "auv2", "ingress", "put", key)
        assert not decide(POLICY, "stranger", "ingress", "put", key)
    assert not decide(revoked, "auv2", "egress", "put", K.acoustic_rx("auv2"))
    assert decide(revoked, "auv1", "ingress", "put", K.acoustic_tx("auv1"))
    assert POLICY["default_permission"] == "deny"
    assert {s["id"] for s in POLICY["subjects"]} == {f"cn:{n}" for n in IDENTITIES if n not in ("emulator", "stranger")}


def test_names_that_clash_are_refused() -> None:
    with pytest.raises(ConfigError):
        fleet_policy(K, ("auv1", "sim"), ("operator",))
    with pytest.raises(ConfigError):
        fleet_policy(K, ("auv1",), ("auv1",))


def test_without_identities_every_remote_may_do_all_but_forge_arrivals_or_hear_transmissions() -> None:
    policy = remote_policy(K, VEHICLES)
    for cn in IDENTITIES:
        assert decide_remote(policy, "ingress", "put", K.faults_set)
        assert not decide_remote(policy, "ingress", "put", K.acoustic_rx("auv1")), cn
        assert not decide_remote(policy, "egress", "put", K.acoustic_tx("auv1"))


def decide_remote(policy: dict[str, Any], flow: str, message: str, key: str) -> bool:
    rules = policy["rules"]
    hit = [r for r in rules if flow in r["flows"] and message in r["messages"]
           and any(includes(k.split("/"), key.split("/")) for k in r["key_exprs"])]
    return not hit if policy["default_permission"] == "allow" else bool(hit)
