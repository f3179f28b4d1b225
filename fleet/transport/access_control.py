"""The router's access-control policy: what each identity may publish, read, ask and announce; nothing else.

With mutual TLS (:mod:`fleet.transport.tls`) the router knows every remote session by its certificate's
common name, so the policy names subjects by ``cert_common_names`` (exact, case-sensitive) under
``default_permission = "deny"``. It is written from one table, :func:`grants`, one :class:`Grant` per
identity (:mod:`fleet.identities`):

* a **vehicle** publishes only its own transmissions (``acoustic/tx``), telemetry and setpoints, serves
  its own latest state, announces ``alive/agent/<itself>``, and reads only its own arrivals, its own
  keyframes (and their history), the applied faults and the mission clock;
* the **simulator** (``fleet sim``, ``fleet mavsim``) publishes keyframes and truth and serves the
  keyframe history; it reads setpoints and the clock;
* the **dashboard** reads telemetry, truth, packet events, applied faults, every latest state and who is
  alive; it publishes nothing (its fault console acts as an operator, over a session of its own);
* the **recorder** reads everything but the raw acoustic transmissions, and publishes nothing;
* an **operator** publishes fault commands and reads what was applied;
* the **emulator** is the router's own session: Zenoh checks none of its own traffic on the way in, only
  on the way out to each remote, against that remote's rules (measured). So only the emulator publishes
  arrivals (``acoustic/rx``), packet events and applied faults, because no remote may, and a
  transmission reaches only the emulator, because no remote may read another's ``acoustic/tx``.

What Zenoh 1.10.2 needs besides the obvious (measured; the ablation is in the project's TLS research):

* every publisher needs EGRESS ``declare_subscriber`` on key expressions that include the subscribers'
  (a peer only sends what it knows someone subscribed to; without it, one early sample goes through and
  then nothing): ``fleet/<id>/**`` for all, which tells a session what is subscribed, never the data;
* a subscription, queryable, query or token is checked as declared, wildcards included: the rule's key
  expression must *include* it (a subscription to ``vehicle/*/telemetry/*`` is denied by a rule naming
  ``vehicle/auv1/telemetry/*``); puts and replies are checked on their concrete key;
* a queryable's owner needs EGRESS ``query`` on the selector the asker used (``vehicle/*/state/*``);
* a liveliness watcher needs ingress ``declare_liveliness_subscriber`` and ``liveliness_query``, and
  EGRESS ``liveliness_token``.

A session whose certificate names no subject (a revoked identity, or one of another fleet's
certificates signed by this CA) gets ``default_permission``: nothing. :func:`remote_policy` is the policy
without identities (``runtime.security = "none"``): it still keeps transmissions inside the emulator and
arrivals its own, but every remote may do everything else.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from fleet.identities import Identity, fleet_identities
from fleet.keys import FleetKeys

__all__ = ["Grant", "fleet_policy", "grants", "remote_policy"]


@dataclass(frozen=True, kw_only=True)
class Grant:
    """What one identity may do (key expressions of the fleet; the policy is written from these).

    Attributes:
        identity: The certificate common name.
        publishes: Keys it may put on.
        subscribes: Key expressions it may subscribe to.
        reads: Keys it may be sent (puts routed to it); default: ``subscribes``.
        hidden: Keys it may never be sent, even inside ``reads``.
        queries: Selectors it may ``get`` (and be answered on).
        serves: Key expressions of its queryables (and their replies).
        asked_with: Selectors its queryables may be asked with (by those allowed to query them).
        tokens: Liveliness tokens it may declare.
        watches: Liveliness key expressions it may watch (join/leave and ``get``).
    """

    identity: str
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    reads: tuple[str, ...] | None = None
    hidden: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    asked_with: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watches: tuple[str, ...] = ()


def _vehicle(k: FleetKeys, v: str) -> Grant:
    return Grant(
        identity=v,
        publishes=(k.acoustic_tx(v), k.vehicle_telemetry(v), k.setpoint(v)),
        subscribes=(k.acoustic_rx(v), k.sim_frames(v), k.faults_applied),
        queries=(k.clock, k.sim_history_expr(v)),
        serves=(k.vehicle_state(v),),
        asked_with=(k.all_state,),
        tokens=(k.alive("agent", v),),
    )


def _shoreside(k: FleetKeys, identity: Identity) -> Grant:
    if identity.role == "sim":
        return Grant(
            identity=identity.name,
            publishes=(k.all_sim_frames, k.all_truth),
            subscribes=(k.all_setpoints,),
            queries=(k.clock,),
            serves=(k.all_sim_history,),
            asked_with=(k.all_sim_history,),
            tokens=(k.alive_expr("sim"),),
            watches=(k.alive_expr("agent"),),  # a vehicle whose agent is gone drifts
        )
    if identity.role == "dashboard":
        return Grant(
            identity=identity.name,
            subscribes=(k.all_telemetry, k.all_truth, k.emulator_events, k.faults_applied),
            queries=(k.all_state, k.faults_applied, k.clock),
            tokens=(k.alive_expr("dashboard"),),
            watches=(k.all_alive,),
        )
    if identity.role == "recorder":
        return Grant(
            identity=identity.name,
            subscribes=(k.everything,),
            hidden=(k.all_acoustic_tx,),
            queries=(k.all_state, k.faults_applied, k.clock),
            tokens=(k.alive_expr("recorder"),),
            watches=(k.all_alive,),
        )
    if identity.role == "operator":
        return Grant(
            identity=identity.name,
            publishes=(k.faults_set,),
            subscribes=(k.faults_applied,),
            queries=(k.faults_applied, k.clock),
        )
    return Grant(identity=identity.name)  # the emulator: the router's own session needs no rule


def grants(keys: FleetKeys, vehicles: Sequence[str], operators: Sequence[str]) -> tuple[Grant, ...]:
    """The role table: one :class:`Grant` per identity of the fleet (:func:`fleet.identities.fleet_identities`).

    Raises:
        ConfigError: The names clash (a vehicle named like a shoreside identity or an operator).
    """
    out = []
    for ident in fleet_identities(vehicles, operators):
        out.append(_vehicle(keys, ident.name) if ident.role == "vehicle" else _shoreside(keys, ident))
    return tuple(out)


def _rule(rid: str, flow: str, messages: Iterable[str], key_exprs: Iterable[str], *, deny: bool = False) -> dict[str, Any]:
    return {"id": rid, "permission": "deny" if deny else "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(dict.fromkeys(key_exprs))}


def _rules(g: Grant, everything: str) -> list[dict[str, Any]]:
    """The allow (and deny) rules of one grant, ids ``<identity>:<what>``."""
    n, rules = g.identity, []
    if g.publishes:
        rules.append(_rule(f"{n}:publish", "ingress", ["put"], g.publishes))
    if g.subscribes:
        rules.append(_rule(f"{n}:subscribe", "ingress", ["declare_subscriber"], g.subscribes))
    reads = g.subscribes if g.reads is None else g.reads
    if reads:
        rules.append(_rule(f"{n}:read", "egress", ["put"], reads))
    if g.hidden:
        rules.append(_rule(f"{n}:hidden", "egress", ["put"], g.hidden, deny=True))
    if g.queries:
        rules.append(_rule(f"{n}:query", "ingress", ["query"], g.queries))
        rules.append(_rule(f"{n}:answers", "egress", ["reply", "declare_queryable"], g.queries))
    if g.serves:
        rules.append(_rule(f"{n}:serve", "ingress", ["declare_queryable", "reply"], g.serves))
    if g.asked_with:
        rules.append(_rule(f"{n}:asked", "egress", ["query"], g.asked_with))
    if g.tokens:
        rules.append(_rule(f"{n}:token", "ingress", ["liveliness_token"], g.tokens))
    if g.watches:
        rules.append(_rule(f"{n}:watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], g.watches))
        rules.append(_rule(f"{n}:seen", "egress", ["liveliness_token"], g.watches))
    if rules:  # a publisher (or asker) must learn what is subscribed (see the module docstring)
        rules.append(_rule(f"{n}:interests", "egress", ["declare_subscriber"], [everything]))
    return rules


def fleet_policy(
    keys: FleetKeys, vehicles: Sequence[str], operators: Sequence[str], *, revoked: Sequence[str] = ()
) -> dict[str, Any]:
    """The ``access_control`` object of the router with mutual TLS: default deny, one subject per identity.

    Args:
        keys: The fleet's key expressions.
        vehicles: Every vehicle (each its own identity).
        operators: The identities that may change the channel.
        revoked: Identities whose certificates the router no longer honours (no subject: nothing allowed).

    Raises:
        ConfigError: The names clash.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for g in grants(keys, vehicles, operators):
        own = _rules(g, keys.everything)
        if g.identity in revoked or not own:
            continue
        subject = f"cn:{g.identity}"
        subjects.append({"id": subject, "cert_common_names": [g.identity]})
        rules.extend(own)
        policies.append({"id": f"policy:{g.identity}", "rules": [r["id"] for r in own], "subjects": [subject]})
    if not policies:  # Zenoh refuses empty lists: a rule that allows nothing to nobody
        rules.append(_rule("nobody:nothing", "ingress", ["put"], [keys.everything], deny=True))
        subjects.append({"id": "cn:nobody", "cert_common_names": ["-"]})
        policies.append({"id": "policy:nobody", "rules": ["nobody:nothing"], "subjects": ["cn:nobody"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def remote_policy(keys: FleetKeys, vehicles: Sequence[str]) -> dict[str, Any]:
    """The policy without identities (``runtime.security = "none"``): every remote is the same subject.

    Acoustic transmissions are relayed to no remote (only the emulator's own subscriber receives them),
    and no remote may publish what the emulator owns (arrivals, events, applied faults). Everything else
    is allowed to everyone who reaches the router.
    """
    owned = [keys.acoustic_rx(v) for v in vehicles] + [keys.emulator_events, keys.faults_applied]
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {"id": "acoustic_tx_stays_in_emulator", "permission": "deny", "flows": ["egress"],
             "messages": ["put", "delete"], "key_exprs": [keys.all_acoustic_tx]},
            {"id": "only_emulator_publishes_arrivals_and_events", "permission": "deny", "flows": ["ingress"],
             "messages": ["put", "delete"], "key_exprs": owned},
        ],
        "subjects": [{"id": "every_remote"}],
        "policies": [{"rules": ["acoustic_tx_stays_in_emulator", "only_emulator_publishes_arrivals_and_events"],
                      "subjects": ["every_remote"]}],
    }
