"""The fault console's requests and one-click scenarios, as :class:`~fleet.wire.messages.FaultCommand` values.

Pure: a scenario is a list of commands to send now and, for a timed one, the mission duration after
which the console clears them again. What the emulator actually applies comes back as
:class:`~fleet.wire.messages.FaultsApplied`; the console shows that, never the request.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final, Literal

from fleet.wire.messages import FaultCommand, FaultSpec

__all__ = [
    "ALL_LINKS",
    "LOSS_MODELS",
    "Scenario",
    "clear_command",
    "describe_command",
    "describe_spec",
    "link_choices",
    "parse_link",
    "scenarios",
    "set_command",
]

ALL_LINKS: Final = "all links"
LOSS_MODELS: Final[tuple[str, ...]] = ("keep", "none", "bernoulli", "gilbert", "field")
LossModelName = Literal["none", "bernoulli", "gilbert", "field"]

_ids = itertools.count(1)


def _request_id(prefix: str) -> str:
    return f"{prefix}-{next(_ids)}"


def link_choices(vehicles: Sequence[str]) -> tuple[str, ...]:
    """The console's scope choices: every link, then each pair of vehicles (both ways)."""
    pairs = [f"{a} <-> {b}" for a, b in itertools.combinations(vehicles, 2)]
    return (ALL_LINKS, *pairs)


def parse_link(choice: str) -> tuple[str, str] | None:
    """The link of a scope choice (None for every link).

    Raises:
        ValueError: Not a choice of :func:`link_choices`.
    """
    if choice == ALL_LINKS:
        return None
    parts = [p.strip() for p in choice.split("<->")]
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"fault scope must be {ALL_LINKS!r} or 'a <-> b', got {choice!r}")
    return parts[0], parts[1]


def set_command(
    *,
    link: tuple[str, str] | None,
    loss_model: str = "keep",
    loss_probability: float | None = None,
    burst_packets: float | None = None,
    rate: int | None = None,
    blackout: bool | None = None,
    range_limit_m: float | None = None,
    prefix: str = "console",
) -> FaultCommand:
    """A ``set`` command for one scope; ``keep`` / None leave a setting as it is.

    Raises:
        ValueError: An unknown loss model, a probability outside [0, 1], or a model without a probability.
    """
    if loss_model not in LOSS_MODELS:
        raise ValueError(f"loss model must be one of {LOSS_MODELS}, got {loss_model!r}")
    model: LossModelName | None = None if loss_model == "keep" else loss_model  # type: ignore[assignment]
    p = loss_probability if model is not None and model != "none" else None
    return FaultCommand(
        request_id=_request_id(prefix),
        action="set",
        link=link,
        both_ways=True,
        loss_model=model,
        loss_probability=p,
        burst_packets=burst_packets if model == "gilbert" else None,
        rate=rate,
        blackout=blackout,
        range_limit_m=range_limit_m,
    )


def clear_command(link: tuple[str, str] | None = None, prefix: str = "console") -> FaultCommand:
    """Clear every fault, or the settings of one link."""
    return FaultCommand(request_id=_request_id(prefix), action="clear", link=link)


@dataclass(frozen=True, kw_only=True, slots=True)
class Scenario:
    """A one-click fault scenario.

    Attributes:
        name: The button's label.
        commands: Built when clicked (fresh request ids).
        duration_s: Mission seconds after which the console clears every fault; None: stays on.
    """

    name: str
    commands: Callable[[], list[FaultCommand]]
    duration_s: float | None = None


def scenarios(vehicles: Sequence[str]) -> tuple[Scenario, ...]:
    """The console's scenarios for a fleet of ``vehicles``."""
    out = [
        Scenario(
            name="100 % loss, all links",
            commands=lambda: [set_command(link=None, loss_model="bernoulli", loss_probability=1.0, prefix="scenario")],
        ),
        Scenario(
            name="50 % bursty loss for 5 minutes",
            commands=lambda: [
                set_command(
                    link=None, loss_model="gilbert", loss_probability=0.5, burst_packets=4.0, prefix="scenario"
                )
            ],
            duration_s=300.0,
        ),
        Scenario(
            name="field loss 20 % (trial)",
            commands=lambda: [set_command(link=None, loss_model="field", loss_probability=0.2, prefix="scenario")],
        ),
        Scenario(
            name="range limit 150 m",
            commands=lambda: [set_command(link=None, range_limit_m=150.0, prefix="scenario")],
        ),
    ]
    for v in vehicles:
        others = [w for w in vehicles if w != v]
        if not others:
            continue

        def silent(v: str = v, others: Sequence[str] = tuple(others)) -> list[FaultCommand]:
            return [set_command(link=(v, w), blackout=True, prefix="scenario") for w in others]

        out.append(Scenario(name=f"vehicle {v} silent", commands=silent))
    out.append(Scenario(name="clear all faults", commands=lambda: [clear_command(prefix="scenario")]))
    return tuple(out)


def describe_command(cmd: FaultCommand) -> str:
    """One line for the event list."""
    scope = "all links" if cmd.link is None else f"{cmd.link[0]} <-> {cmd.link[1]}"
    if cmd.action != "set":
        return f"{cmd.action} {scope}"
    parts = []
    if cmd.loss_model is not None:
        parts.append(
            f"loss {cmd.loss_model}" + ("" if cmd.loss_probability is None else f" p={cmd.loss_probability:.2f}")
        )
    if cmd.rate is not None:
        parts.append(f"rate {cmd.rate}")
    if cmd.blackout is not None:
        parts.append("blackout on" if cmd.blackout else "blackout off")
    if cmd.range_limit_m is not None:
        parts.append(f"range limit {cmd.range_limit_m:.0f} m")
    return f"set {scope}: " + (", ".join(parts) or "nothing")


def describe_spec(spec: FaultSpec) -> str:
    """One line for an active fault scope, as the emulator applies it."""
    if spec.link is None:
        scope = "all links"
    else:
        scope = f"{spec.link[0]} {'<->' if spec.both_ways else '->'} {spec.link[1]}"
    parts = []
    if spec.loss is not None:
        params = ", ".join(f"{k}={v:.3g}" for k, v in spec.loss.params)
        parts.append(f"loss {spec.loss.kind} ({params})")
    if spec.rate is not None:
        parts.append(f"rate {spec.rate}")
    if spec.blackout is not None:
        parts.append("BLACKOUT" if spec.blackout else "no blackout")
    if spec.range_limit_m is not None:
        parts.append(f"range limit {spec.range_limit_m:.0f} m")
    return f"{scope}: " + (", ".join(parts) or "no change")
