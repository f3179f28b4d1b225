"""``fleet faults set|clear|show``: change the acoustic channel of a running fleet.

A short-lived Zenoh client (it fails fast when no router answers) publishes one
:class:`~fleet.wire.messages.FaultCommand` on ``emulator/faults/set`` and prints the
:class:`~fleet.wire.messages.FaultsApplied` the emulator answers on ``emulator/faults/applied``. The
emulator applies a command between two transmissions, so from the next TDMA slot on. Examples::

    fleet faults set --config X --loss 0.5 --model gilbert --link auv1-auv2 --rate 1
    fleet faults set --config X --blackout --link auv1,auv2 --one-way
    fleet faults set --config X --range-limit 800
    fleet faults clear --config X [--link auv1-auv2]
    fleet faults show --config X

It acts as an operator identity (``--operator NAME``, env ``FLEET_OPERATOR``, default the first of
``runtime.operators``), with that operator's certificate from ``--credentials DIR``: the router lets no
other identity publish a fault command.

Exit status: 0 when applied, 2 with a one-line error when the emulator refused it or did not answer.
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import time
import uuid
from collections.abc import Mapping, Sequence

from fleet import process_kit
from fleet.errors import ConfigError, FleetError
from fleet.keys import FleetKeys
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import FaultCommand, FaultsApplied, FaultSpec

__all__ = ["describe", "main", "parse_link"]


def parse_link(text: str, vehicles: Sequence[str]) -> tuple[str, str]:
    """``a-b`` or ``a,b`` as a pair of this fleet's vehicles (names may themselves contain ``-``).

    Raises:
        ConfigError: Not two different vehicles of the fleet.
    """
    known = set(vehicles)
    candidates: list[tuple[str, str]] = []
    if "," in text:
        parts = [p.strip() for p in text.split(",")]
        if len(parts) == 2:
            candidates.append((parts[0], parts[1]))
    else:
        for i, c in enumerate(text):
            if c == "-":
                candidates.append((text[:i], text[i + 1 :]))
    for a, b in candidates:
        if a in known and b in known and a != b:
            return a, b
    raise ConfigError(f"--link must name two vehicles of the fleet as A-B or A,B ({', '.join(vehicles)}), got {text!r}")


def _loss_text(spec: FaultSpec) -> str:
    if spec.loss is None:
        return ""
    params = " ".join(f"{k}={v:g}" for k, v in spec.loss.params)
    return f"loss {spec.loss.kind} ({params})"


def describe(msg: FaultsApplied) -> str:
    """The active faults, one scope per line."""
    if not msg.active:
        return "no faults active"
    lines = []
    for s in msg.active:
        scope = "every link" if s.link is None else f"{s.link[0]}{' <-> ' if s.both_ways else ' -> '}{s.link[1]}"
        parts = [p for p in (
            _loss_text(s),
            f"rate {s.rate}" if s.rate is not None else "",
            {True: "blackout", False: "no blackout", None: ""}[s.blackout],
            f"range limit {s.range_limit_m:g} m" if s.range_limit_m is not None else "",
        ) if p]
        lines.append(f"  {scope}: {', '.join(parts) or 'defaults'}")
    return "active faults:\n" + "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet faults", description="Change the acoustic channel of a running fleet.")
    sub = p.add_subparsers(dest="action", required=True)
    for action, text in (
        ("set", "apply faults to every link or to one link"),
        ("clear", "remove every fault (or one link's)"),
        ("show", "print the active faults"),
    ):
        s = sub.add_parser(action, help=text)
        process_kit.add_common_args(s)
        s.add_argument("--timeout", type=float, default=5.0, help="wall seconds to wait for the emulator (default 5)")
        s.add_argument("--operator", default=os.environ.get("FLEET_OPERATOR") or None,
                       help="the operator identity to act as (env FLEET_OPERATOR; default the first of runtime.operators)")
        if action in ("set", "clear"):
            s.add_argument("--link", help="two vehicles, A-B or A,B (default: every link)")
            s.add_argument("--one-way", action="store_true", help="only A -> B (default: both ways)")
        if action == "set":
            s.add_argument("--loss", type=float, help="payload loss probability in [0, 1]")
            s.add_argument(
                "--model", choices=["none", "bernoulli", "gilbert", "field"], default=None,
                help="loss model for --loss (default bernoulli)",
            )
            s.add_argument("--burst", type=float, help="mean burst length of the gilbert model, packets")
            s.add_argument("--rate", type=int, help="modem rate 0-5 forced on the senders of the scope")
            b = s.add_mutually_exclusive_group()
            b.add_argument("--blackout", action="store_true", default=None, help="nothing crosses the link")
            b.add_argument("--no-blackout", dest="blackout", action="store_false", help="lift a wider blackout")
            s.add_argument("--range-limit", type=float, metavar="M", help="copies beyond this 3-D range are lost, m")
    return p


def _command(args: argparse.Namespace, vehicles: Sequence[str]) -> FaultCommand:
    rid = uuid.uuid4().hex[:12]
    link = parse_link(args.link, vehicles) if getattr(args, "link", None) else None
    both = not getattr(args, "one_way", False)
    if args.action != "set":
        return FaultCommand(request_id=rid, action=args.action, link=link, both_ways=both)
    model = args.model
    if model is None and args.loss is not None:
        model = "bernoulli"
    try:
        cmd = FaultCommand(
            request_id=rid, action="set", link=link, both_ways=both, loss_model=model, loss_probability=args.loss,
            burst_packets=args.burst, rate=args.rate, blackout=args.blackout, range_limit_m=args.range_limit,
        )
    except ValueError as exc:
        raise ConfigError(f"fleet faults set: {exc}") from exc
    if all(getattr(cmd, f) is None for f in ("loss_model", "rate", "blackout", "range_limit_m")):
        raise ConfigError("fleet faults set needs at least one of --loss, --model, --rate, --blackout, --range-limit")
    return cmd


def send(
    transport_settings: Mapping[str, object], keys: FleetKeys, cmd: FaultCommand, timeout_s: float
) -> FaultsApplied:
    """Publish ``cmd`` and wait for the emulator's answer (re-sent each second until then).

    Raises:
        FleetError: No router, or no answer within ``timeout_s``.
    """
    from fleet.transport.port import TransportError
    from fleet.transport.zenoh_config import build
    from fleet.transport.zenoh_transport import ZenohTransport

    answers: queue.Queue[bytes] = queue.Queue(maxsize=256)

    def on_applied(key: str, payload: bytes) -> None:
        try:
            answers.put_nowait(payload)
        except queue.Full:
            pass

    decoder = MessageDecoder("fleet faults", strict=False)
    deadline = time.monotonic() + timeout_s
    while True:  # a busy router may miss one connection attempt: try again until the deadline
        try:
            t = ZenohTransport(build(transport_settings), name="faults-cli").start()
            break
        except TransportError:
            if time.monotonic() >= deadline:
                raise
    with t:
        t.subscribe(keys.faults_applied, on_applied)
        data = encode(cmd)
        next_send = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                t.publish(keys.faults_set, data, reliable=True)
                next_send = time.monotonic() + 1.0
            try:
                payload = answers.get(timeout=0.05)
            except queue.Empty:
                continue
            msg = decoder.decode(payload, FaultsApplied)
            if msg is not None and msg.request_id == cmd.request_id:
                return msg
    raise FleetError(f"no channel emulator answered within {timeout_s:g} s (is `fleet emulator` running?)")


def main(argv: Sequence[str] | None = None) -> int:
    from fleet.transport.port import TransportError
    from fleet.transport.zenoh_config import tool_settings

    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    cfg = process_kit.config_from_args(args)
    if not 0 < args.timeout <= 600:
        raise ConfigError(f"--timeout must be in (0, 600] s, got {args.timeout}")
    keys = FleetKeys(cfg.runtime.fleet_id)
    ep = process_kit.router_endpoint(cfg, args.router)
    cmd = _command(args, tuple(cfg.vehicles))
    operator = args.operator or cfg.runtime.operators[0]
    if operator not in cfg.runtime.operators:
        raise ConfigError(f"--operator {operator!r} is not one of runtime.operators {list(cfg.runtime.operators)}")
    credentials = process_kit.credentials_for(cfg, args.credentials, operator)
    settings = tool_settings(router=ep, timeout_ms=int(min(args.timeout, 2.0) * 1000), shared_memory=False,
                             credentials=credentials)
    try:
        msg = send(settings, keys, cmd, args.timeout)
    except TransportError as exc:
        trust = f", and does it trust {operator}'s certificate?" if credentials is not None else "?"
        raise FleetError(f"no router answered at {ep} (is `fleet emulator` running there{trust})") from exc
    if not msg.ok:
        print(f"error: the emulator refused it: {msg.error}", file=sys.stderr)
        return 2
    verb = {"set": "applied", "clear": "cleared", "show": "shown"}[cmd.action]
    print(f"{verb} at mission time {msg.applied_at_s:.1f} s; {describe(msg)}")
    return 0
