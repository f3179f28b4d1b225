"""Who is who in a fleet: one identity per process that may join its Zenoh router, and each one's role.

An identity is the common name (CN) of a certificate issued by the fleet's authority
(:mod:`fleet.certificate_authority`); the router's access-control policy
(:mod:`fleet.transport.access_control`) grants each role what it needs and nothing else:

===========  ==========================  ===================================================================
role         identities                  process
===========  ==========================  ===================================================================
vehicle      each vehicle's name         ``fleet agent --vehicle NAME``
emulator     ``emulator``                ``fleet emulator`` (the router itself)
sim          ``sim``                     ``fleet sim`` and every ``fleet mavsim`` (simulated truth, keyframes)
dashboard    ``dashboard``               ``fleet dashboard`` (read-only; its fault console acts as an operator)
recorder     ``recorder``                ``fleet record`` (read-only: everything but raw acoustic transmissions)
operator     ``runtime.operators``       ``fleet faults`` and the dashboard's fault console
===========  ==========================  ===================================================================

A vehicle may not be named like a shoreside identity or an operator: the name is the identity.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final, Literal

from fleet.errors import ConfigError
from fleet.keys import validate_name

__all__ = [
    "DASHBOARD",
    "EMULATOR",
    "RECORDER",
    "SHORESIDE",
    "SIMULATOR",
    "Identity",
    "Role",
    "fleet_identities",
    "identity_problems",
]

Role = Literal["vehicle", "emulator", "sim", "dashboard", "recorder", "operator"]

EMULATOR: Final = "emulator"
SIMULATOR: Final = "sim"
DASHBOARD: Final = "dashboard"
RECORDER: Final = "recorder"
SHORESIDE: Final[tuple[str, ...]] = (EMULATOR, SIMULATOR, DASHBOARD, RECORDER)
"""The fleet's shoreside identities, each also its role's name."""


@dataclass(frozen=True, slots=True)
class Identity:
    """One certificate's common name and what it is allowed to be."""

    name: str
    role: Role


def identity_problems(vehicles: Iterable[str], operators: Sequence[str]) -> list[str]:
    """Why these vehicle and operator names cannot all be identities of one fleet (empty when they can)."""
    problems = []
    vehicles = list(vehicles)
    for op in operators:
        try:
            validate_name(op, "operator")
        except ValueError as exc:
            problems.append(str(exc))
    for name in [*vehicles, *operators]:
        if name in SHORESIDE:
            problems.append(f"{name!r} is a shoreside identity and cannot name a vehicle or an operator")
    for op in set(vehicles) & set(operators):
        problems.append(f"{op!r} names both a vehicle and an operator")
    if len(set(operators)) != len(operators):
        problems.append(f"operators are listed twice: {list(operators)}")
    return problems


def fleet_identities(vehicles: Iterable[str], operators: Sequence[str]) -> tuple[Identity, ...]:
    """Every identity of a fleet: its vehicles, the shoreside processes and its operators, in that order.

    Raises:
        ConfigError: A name is not a valid identity or is used twice.
    """
    vehicles = list(vehicles)
    problems = identity_problems(vehicles, operators)
    if problems:
        raise ConfigError(f"the fleet's identities clash: {'; '.join(problems)}")
    out = [Identity(v, "vehicle") for v in vehicles]
    out += [Identity(EMULATOR, "emulator"), Identity(SIMULATOR, "sim"), Identity(DASHBOARD, "dashboard"),
            Identity(RECORDER, "recorder")]
    out += [Identity(op, "operator") for op in operators]
    return tuple(out)
