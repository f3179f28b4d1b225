"""The ``fleet`` command line.

``fleet run CONFIG --out DIR``      seeded, in-process simulated survey, as fast as the CPU allows
``fleet replay --mcap FILE``        a recorded mission played back into the dashboard (play, pause, seek)
``fleet replay --alog FILE ...``    coverage map and metrics of a logged survey
``fleet mavsim --config X ...``     a simulated vehicle that speaks MAVLink (see ``fleet mavsim --help``)
``fleet up CONFIG``                 the whole fleet as separate processes: emulator, agents, simulator, dashboard
``fleet emulator|agent|sim|dashboard --config X``   one piece of the fleet, for deployment
``fleet faults set|clear|show``     change the acoustic channel of a running fleet
``fleet keys init|issue|show``      the fleet's certificate authority and one certificate per identity
``fleet record --config X --out F`` record the fleet's bus into an MCAP file for Foxglove
``fleet compile CONFIG``            compile the vehicle's kernels ahead of the mission (vehicle computers, images)

Each subcommand after ``replay`` lives in its own module with its own ``main(argv)`` (:data:`_MODULES`).

Entry points print; errors are one line a person can act on, never a traceback: exit status 2 for a
usage error (a bad option, config or input file), 1 for a failure at run time (no router answering, a
mission that fails), 130 when interrupted. ``-v`` and ``--version`` may come before or after the
subcommand.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from fleet import process_kit
from fleet.config import load_config, parse_polygon
from fleet.errors import ConfigError, FleetError, InputError

__all__ = ["main"]

# Subcommands with their own argument parsers: name -> (module with ``main(argv) -> int``, one-line help).
_MODULES: dict[str, tuple[str, str]] = {
    "up": ("commands.up", "start the whole fleet as separate processes (emulator, agents, simulator, dashboard)"),
    "emulator": ("channel_emulator.runtime.emulator_process", "the channel emulator with the embedded Zenoh router"),
    "agent": ("vehicle_agent.runtime.agent_process", "one vehicle agent (a Zenoh peer)"),
    "sim": ("simulation.sim_process", "the fleet simulator over Zenoh (truth and sensors of every sim-driven vehicle)"),
    "dashboard": ("shoreside.dashboard_process", "the shoreside dashboard in the browser"),
    "faults": ("commands.faults", "set, clear or show acoustic channel faults of a running fleet"),
    "record": ("commands.record", "record the fleet's bus into an MCAP file (opens in Foxglove)"),
    "mavsim": ("simulation.mavsim_process", "a simulated vehicle that speaks MAVLink"),
    "compile": ("commands.compile", "compile the vehicle's kernels for a mission, before its clock starts"),
    "keys": ("commands.keys", "the fleet's certificate authority and one certificate per identity (init, issue, show)"),
}


def _cmd_run(args: argparse.Namespace) -> int:
    from commands.run import run_and_write

    overrides = list(args.set or [])
    if args.seed is not None:
        overrides.append(f"mission.seed={args.seed}")
    if args.planner is not None:
        overrides.append(f'mission.planner="{args.planner}"')
    if args.comms is not None:
        overrides.append(f"channel.comms={'true' if args.comms == 'on' else 'false'}")
    cfg = load_config(args.config, overrides)
    out = Path(args.out)
    result = run_and_write(cfg, out, progress=not args.quiet).as_dict()
    for name, v in result["vehicles"].items():
        print(
            f"{name}: planner {result['planner']}, path {v['path_length_m']:.0f} m, "
            f"{v['duration_s']:.0f} s; estimate covered {v['estimate']['fraction_covered']:.3f} "
            f"(mean {v['estimate']['mean_confidence']:.3f}); truth covered {v['truth']['fraction_covered']:.3f} "
            f"(mean {v['truth']['mean_confidence']:.3f}); complete: {v['complete']}; GPS fixes {v['gps_fixes']}"
        )
    if "traffic" in result:
        from commands.up_results import traffic_line

        print(traffic_line(result["traffic"]))
    print(f"results: {out / 'result.json'}")
    return 0


def _pair(text: str, what: str) -> tuple[str, str]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"{what} must be two comma-separated names, got {text!r}")
    return parts[0], parts[1]


def _cmd_replay(args: argparse.Namespace) -> int:
    if args.mcap is not None:
        if args.alog is not None:
            raise ConfigError("give either --mcap (a recorded mission) or --alog (a MOOS log), not both")
        from commands.playback import run

        return run(args)
    if args.alog is None:
        raise ConfigError("fleet replay needs --mcap FILE (a recorded mission) or --alog FILE (a MOOS log)")
    if args.workspace is None or args.sensor_curve is None:
        raise ConfigError("fleet replay --alog needs --workspace and --sensor-curve")
    from commands.pictures import save_map_png
    from commands.replay import replay_alog, write_authors_csv
    from vehicle_agent.sensor_curve import SensorCurve, find_curve

    if args.sigma is not None and args.sigma_alog is not None:
        raise ConfigError("give either --sigma or --sigma-alog, not both")
    for option in ("json", "png", "csv"):  # before the computation, not after it
        target = getattr(args, option)
        if target and not Path(target).resolve().parent.is_dir():
            raise ConfigError(f"--{option} {target}: the folder {Path(target).parent} does not exist")
    curve = SensorCurve.from_csv(find_curve(args.sensor_curve))
    res = replay_alog(
        args.alog,
        xy_keys=_pair(args.xy, "--xy"),
        workspace=parse_polygon(args.workspace, key="--workspace"),
        curve=curve,
        sigma_m=args.sigma if args.sigma_alog is None else None,
        sigma_alog=args.sigma_alog,
        sigma_keys=_pair(args.sigma_keys, "--sigma-keys"),
        pass_credit=args.pass_credit,
        levels=args.levels,
    )
    summary = res.as_dict()
    print(
        f"mean confidence {summary['mean_confidence']:.4f}, fraction covered {summary['fraction_covered']:.4f}, "
        f"path {summary['path_length_m']:.1f} m, {summary['cells']} cells, {summary['samples']} samples, "
        f"{summary['skipped_lines']} unparseable lines skipped"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    if args.csv:
        write_authors_csv(res.coverage.mean_confidence_grid, args.csv)
    if args.png:
        save_map_png(
            res.coverage.mean_confidence_grid,
            res.coverage.workspace,
            args.png,
            title=f"{Path(args.alog).name}: mean confidence {summary['mean_confidence']:.3f}",
            label="mean confidence",
            track=res.track[:, 1:],
        )
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet", description="Cooperative, uncertainty-aware seabed survey fleet.")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level (before or after the subcommand)")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a seeded in-process simulated survey")
    r.add_argument("config", help="mission TOML file")
    r.add_argument("--out", required=True, help="output folder (created)")
    r.add_argument("--planner", choices=["adaptive", "zero-error", "worst-case"])
    r.add_argument("--seed", type=int)
    r.add_argument("--comms", choices=["on", "off"], help="acoustic communication between vehicles (default: the config's)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value, e.g. coverage.levels=128")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)

    q = sub.add_parser("replay", help="a recorded mission into the dashboard (--mcap), or the coverage of a MOOS alog")
    q.add_argument("--alog", help="a MOOS alog: its coverage map and metrics")
    q.add_argument("--xy", default="RTK_X,RTK_Y", help="x,y variable names (default RTK_X,RTK_Y)")
    q.add_argument("--sigma", type=float, help="fixed position sigma per axis (m); default 1.0")
    q.add_argument("--sigma-alog", help="alog with position variances")
    q.add_argument("--sigma-keys", default="SIGMA_XX,SIGMA_YY", help="variance variable names (m^2)")
    q.add_argument("--workspace", help="MOOS polygon, e.g. 50,-60:250,-60:250,-310:50,-310 (with --alog)")
    q.add_argument("--sensor-curve", help="CSV of y_m,confidence, or a built-in curve by name (with --alog)")
    q.add_argument("--pass-credit", choices=["per-pass", "per-sample"], default="per-pass")
    q.add_argument("--levels", type=int, default=64, help="confidence levels (default 64)")
    q.add_argument("--json", help="write the metrics as JSON")
    q.add_argument("--png", help="write a picture of the map")
    q.add_argument("--csv", help="write the map in the authors' CSV layout")
    from commands.playback import add_arguments

    add_arguments(q)
    q.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a value of the recording's config")
    q.set_defaults(func=_cmd_replay, sigma=None)

    for name, (_, text) in _MODULES.items():
        sub.add_parser(name, help=f"{text} (fleet {name} --help)", add_help=False)
    return p


_GLOBAL_FLAGS: Final = frozenset({"-v", "--verbose"})
_NEGATIVE: Final = re.compile(r"^-\d")


def _split_globals(argv: Sequence[str]) -> tuple[bool, bool, list[str]]:
    """(verbose, version, the rest): ``-v`` and ``--version`` count before or after the subcommand."""
    verbose = any(a in _GLOBAL_FLAGS for a in argv)
    version = "--version" in argv
    rest = [a for a in argv if a not in _GLOBAL_FLAGS and a != "--version"]
    return verbose, version, rest


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--opt -155,-110:...`` as ``--opt=-155,-110:...``: argparse would take a value that starts with a
    minus sign for an option, and coordinates west or south of the origin are normal."""
    out: list[str] = []
    for a in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE.match(a):
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


def _exit_code(exc: FleetError) -> int:
    """2 for a usage error (a bad option, config or input file), 1 for a failure at run time."""
    return 2 if isinstance(exc, ConfigError | InputError) else 1


def main(argv: Sequence[str] | None = None) -> int:
    verbose, version, rest = _split_globals(list(sys.argv[1:] if argv is None else argv))
    if version:
        print(f"fleet {_version()}")
        return 0
    rest = _join_negative_values(rest)
    process_kit.setup_logging(verbose)
    try:
        if rest[:1] and rest[0] in _MODULES:  # its own argument parser, imported only now
            import importlib

            module = importlib.import_module(_MODULES[rest[0]][0])
            return int(module.main(rest[1:] + (["-v"] if verbose and _takes_verbose(rest[0]) else [])))
        args = _parser().parse_args(rest)
        if args.command == "replay" and args.alog and args.sigma is None and args.sigma_alog is None:
            args.sigma = 1.0
        return int(args.func(args))
    except FleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return _exit_code(exc)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _takes_verbose(command: str) -> bool:
    return command not in ("mavsim", "keys")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("seabed-fleet")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
