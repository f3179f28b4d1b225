"""``fleet up``: the whole fleet as separate OS processes on this machine, then its results.

Starts, each as its own process (``python -m commands.cli <piece> ...``) in its own process group with its
output in ``OUT/logs/<piece>.log``: the channel emulator (with the Zenoh router), one ``fleet mavsim`` per
MAVLink vehicle to simulate (``mavsim = true`` in its ``mavlink`` table, or every MAVLink vehicle with
``--mavsim``; it serves the vehicle's endpoint, which must be on this machine), one agent per vehicle,
the simulator (when a vehicle has ``driver = "sim"``) and the dashboard (unless ``--no-dashboard``, and
only when the dashboard is installed). Every piece gets the same config, overrides and mission epoch
(``--epoch``: a few seconds ahead, so that all are up by mission time 0; a mavsim's simulated time is
that mission time). It prints one line per process with where it runs.

Before it fixes the epoch it runs ``fleet compile`` (:mod:`commands.compile`, log ``OUT/logs/compile.log``,
skipped with ``--no-compile``): on a cold numba cache the agents' kernels take about a minute of a core each to
compile, which would otherwise fall after mission time 0 while the simulator flies the vehicles on; with a
warm cache it costs 6 to 9 s (``python -m bench.bench_compile``).

The mission ends when every agent has exited (each exits when its survey is finished); the simulator and
the emulator then end by themselves, and the mavsims and the dashboard are stopped. A piece that crashes
(an agent, the emulator, the simulator, the dashboard) is started again with the same arguments, at most
``--max-restarts`` times with back-off, one printed line per restart (:mod:`commands.supervisor`); an
agent resumes from its journal in ``OUT/journal/``, which a new launch removes with the last mission's
results. A mavsim that exits before its agent is an error (its vehicle is gone), as a piece that crashed
once too often is. Ctrl-C (or SIGTERM) stops everything early. Stopping a process: SIGINT to its group, then SIGTERM, then SIGKILL, each after a timeout. No child
outlives the launcher even if the launcher is killed: each child asks the kernel for SIGTERM when its
parent dies (``PR_SET_PDEATHSIG``).

Finally it writes ``OUT/result.json``, with the same per-vehicle fields as ``fleet run`` (``path_length_m``,
``duration_s``, ``complete``, ``estimate``, ``truth``, the core's counters, ``final_position_error_m``)
plus ``acomms`` and a top-level ``traffic`` block from the emulator; each vehicle's pictures; and keeps
the pieces' own files (``traffic.json``, ``sim.json``, ``agent_<name>.json``, ``mavsim_<name>.csv``, ...).
The ground truth of a vehicle run by ``fleet mavsim`` comes from its truth log and the recording intervals
its agent's driver noted (:mod:`simulation.mavsim_truth`); a real vehicle has none.

Security: with ``runtime.security = "mtls"`` (the default) every piece joins the router over mutual TLS
as its own identity. Given no credentials (``--credentials``, ``FLEET_CREDENTIALS``,
``runtime.credentials``), ``fleet up`` makes throwaway ones for this run in ``OUT/credentials`` (a new CA
and one certificate per identity, :func:`throwaway_credentials`), so the one command is secure too; with
``"none"`` it says that nothing is.

Concurrency: one thread; it only starts, watches and signals processes and reads their files.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from commands.children import Child, report_exits, start_child, stop_all, wait_for_line
from commands.supervisor import RestartPolicy, Supervisor
from commands.up_results import merge_results, print_summary
from fleet import process_kit
from fleet.config import Config
from fleet.errors import ConfigError, FleetError
from fleet.mavlink.endpoint import parse_endpoint

__all__ = ["main", "mavsim_args", "mavsim_vehicles", "throwaway_credentials"]

_AGENT_WRITE_GRACE_S = 30.0  # wall s an agent may still run after the emulator saw every survey finished


# ------------------------------------------------------------------------------------------- mavsim


def _local_hosts() -> set[str]:
    hosts = {"", "0.0.0.0", "::", "localhost", "::1", socket.gethostname()}
    try:
        hosts.update(str(info[4][0]) for info in socket.getaddrinfo(socket.gethostname(), None))
    except OSError:  # no resolvable host name: loopback only
        pass
    return {str(h) for h in hosts}


def _is_local(host: str) -> bool:
    return host.startswith("127.") or host in _local_hosts()


def mavsim_vehicles(cfg: Config, *, all_mavlink: bool) -> list[str]:
    """The MAVLink vehicles ``fleet up`` serves from a ``fleet mavsim``: those with ``mavlink.mavsim``, or
    every MAVLink vehicle with ``all_mavlink`` (``--mavsim``).

    Raises:
        ConfigError: such a vehicle's endpoint is not on this machine.
    """
    names = [n for n, v in cfg.vehicles.items() if v.driver == "mavlink" and (all_mavlink or v.mavlink.mavsim)]
    for name in names:
        endpoint = cfg.vehicles[name].mavlink.endpoint
        if not _is_local(parse_endpoint(endpoint).host):
            raise ConfigError(f"vehicles.{name}.mavlink.endpoint {endpoint!r} is not on this machine: fleet mavsim "
                              "can only simulate a vehicle whose endpoint is local (127.0.0.1, localhost, 0.0.0.0)")
    return names


def mavsim_args(cfg: Config, name: str) -> list[str]:
    """``fleet mavsim`` options (besides config, epoch and overrides) that serve vehicle ``name``'s endpoint:
    the agent's ``tcp:H:P`` is mavsim's ``--listen tcp:H:P``; the agent's ``udpin:H:P`` is mavsim's
    ``--send-to udpout:H:P`` (H = 127.0.0.1 for any address); the agent's ``udpout:H:P`` is mavsim's
    ``--listen udpin:H:P``."""
    m = cfg.vehicles[name].mavlink
    ep = parse_endpoint(m.endpoint)
    if ep.kind == "tcp":
        link = ["--listen", f"tcp:{ep.host}:{ep.port}"]
    elif ep.kind == "udpin":
        host = "127.0.0.1" if ep.host in ("", "0.0.0.0", "::") else ep.host
        link = ["--listen", "none", "--send-to", f"udpout:{host}:{ep.port}"]
    else:
        link = ["--listen", f"udpin:{ep.host}:{ep.port}"]
    return ["--vehicle", name, *link, "--time-scale", repr(cfg.runtime.time_scale), "--system-id", str(m.system_id),
            "--origin", f"{m.origin_lat_deg!r},{m.origin_lon_deg!r}"]


# ------------------------------------------------------------------------------------------- main


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet up", description="The whole fleet as separate processes: emulator, agents, simulator, dashboard."
    )
    p.add_argument("config", help="mission TOML file")
    p.add_argument("--out", default="runs/up", help="output folder (default runs/up)")
    p.add_argument("--time-scale", type=float, help="mission seconds per wall second (default runtime.time_scale)")
    p.add_argument("--no-dashboard", action="store_true", help="do not start the dashboard")
    p.add_argument("--record", metavar="FILE.mcap", help="record the fleet's bus into this MCAP file (fleet record)")
    p.add_argument(
        "--mavsim", action="store_true",
        help="simulate every MAVLink vehicle with fleet mavsim on its endpoint (else those with mavlink.mavsim = true)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    p.add_argument(
        "--start-delay", type=float,
        help="wall seconds from launch to mission time 0 (default 4, or 8 with the dashboard, which starts slowly)",
    )
    p.add_argument("--timeout", type=float, help="stop the fleet after this many wall seconds")
    p.add_argument("--no-compile", action="store_true",
                   help="skip `fleet compile` before the epoch is fixed (when this machine's kernel cache is warm)")
    process_kit.add_credentials_arg(p)
    p.add_argument("--max-restarts", type=int, default=3, metavar="N",
                   help="start a crashed piece again at most N times, with back-off (default 3; 0: never)")
    p.add_argument("--restart-delay", type=float, default=0.0, metavar="S",
                   help="wall seconds before the first restart of a piece (default 0); later ones back off from 1 s")
    p.add_argument("-v", "--verbose", action="store_true", help="pieces log at INFO level")
    return p


@dataclass
class _Pieces:
    """The processes of one ``fleet up``, by role."""

    emulator: Child
    mavsims: list[Child] = field(default_factory=list)
    agents: list[Child] = field(default_factory=list)
    others: list[Child] = field(default_factory=list)  # the simulator and the dashboard

    @property
    def all(self) -> list[Child]:
        return [self.emulator, *self.mavsims, *self.agents, *self.others]


@dataclass(frozen=True)
class _Launch:
    """What every piece of one ``fleet up`` shares."""

    cfg: Config
    config_path: str
    overrides: tuple[str, ...]
    out: Path
    epoch: float
    verbose: bool
    env: dict[str, str]
    credentials: str | None = None

    @property
    def logs(self) -> Path:
        return self.out / "logs"

    def common(self) -> list[str]:
        argv = ["--config", self.config_path, "--epoch", repr(self.epoch), "--out", str(self.out)]
        for o in self.overrides:
            argv += ["--set", o]
        return [*argv, *self.identity(), "-v"] if self.verbose else [*argv, *self.identity()]

    def identity(self) -> list[str]:
        """``--credentials DIR`` for a piece (each finds its own identity's files there)."""
        return ["--credentials", self.credentials] if self.credentials else []

    def start(self, role: str, name: str, argv: list[str]) -> Child:
        return start_child(role, name, argv, self.logs, self.env)


def _start_mavsims(launch: _Launch, names: Sequence[str]) -> list[Child]:
    cfg, mavsims = launch.cfg, []
    for name in names:
        argv = ["mavsim", "--config", launch.config_path, "--epoch", repr(launch.epoch), *mavsim_args(cfg, name),
                "--router", process_kit.router_endpoint(cfg, None), "--truth-log", str(launch.out / f"mavsim_{name}.csv"),
                *launch.identity()]
        for o in launch.overrides:
            argv += ["--set", o]
        mavsims.append(launch.start("mavsim", name, argv))
    for m in mavsims:
        where = wait_for_line(m, f"mavsim {m.name}:", 30.0)
        if where is None:
            raise FleetError(f"mavsim {m.name} did not start: {m.last_line()} (see {m.log_path})")
        print(f"mavsim {m.name}: {where} (pid {m.proc.pid}, log {m.log_path})", flush=True)
    return mavsims


def _start_dashboard(launch: _Launch) -> Child | None:
    import importlib.util

    if importlib.util.find_spec("shoreside.dashboard_process") is None:
        print("dashboard: not installed (shoreside.dashboard_process); running without it", flush=True)
        return None
    argv = ["dashboard", "--config", launch.config_path, *launch.identity()]
    for o in launch.overrides:
        argv += ["--set", o]
    dash = launch.start("dashboard", "dashboard", argv)
    url = wait_for_line(dash, "dashboard:", 30.0)
    print(f"dashboard: did not start (see {dash.log_path})" if url is None else f"dashboard: {url}", flush=True)
    return dash


def _start_recorder(launch: _Launch, path: str) -> Child:
    argv = ["record", *launch.common(), "--out", path]
    rec = launch.start("recorder", "recorder", argv)
    print(f"recorder: {path} (pid {rec.proc.pid}, log {rec.log_path})", flush=True)
    return rec


def _start_pieces(launch: _Launch, pieces: _Pieces, simulated: Sequence[str], *, dashboard: bool,
                  record: str | None) -> None:
    """Start the recorder, the mavsims, the agents, the simulator and the dashboard (the emulator is running)."""
    cfg = launch.cfg
    if record is not None:
        pieces.others.append(_start_recorder(launch, record))
    pieces.mavsims.extend(_start_mavsims(launch, simulated))
    for name, v in cfg.vehicles.items():
        a = launch.start("agent", name, ["agent", *launch.common(), "--vehicle", name])
        pieces.agents.append(a)
        where = "simulated" if v.driver == "sim" else f"MAVLink {v.mavlink.endpoint}"
        if name in simulated:
            where += " (fleet mavsim)"
        print(f"agent {name}: {where} vehicle (pid {a.proc.pid}, log {a.log_path})", flush=True)
    if any(v.driver == "sim" for v in cfg.vehicles.values()):
        s = launch.start("sim", "sim", ["sim", *launch.common()])
        pieces.others.append(s)
        print(f"sim: {cfg.runtime.time_scale:g}x real time (pid {s.proc.pid}, log {s.log_path})", flush=True)
    if dashboard:
        dash = _start_dashboard(launch)
        if dash is not None:
            pieces.others.append(dash)


class _Progress:
    """The terminal's progress line: each agent's latest ``progress`` log line, every ``every_s`` wall s."""

    _LINE: Final = re.compile(r"^progress (\S+): mission (\d+) s, covered ([0-9.]+)$")

    def __init__(self, agents: Sequence[Child], every_s: float = 10.0) -> None:
        self._agents = agents
        self._every_s = every_s
        self._next = time.monotonic() + every_s
        self._latest: dict[str, tuple[int, float]] = {}

    def poll(self) -> None:
        for a in self._agents:
            for line in a.new_lines():
                m = self._LINE.match(line)
                if m:
                    self._latest[m.group(1)] = (int(m.group(2)), float(m.group(3)))
        if time.monotonic() < self._next or not self._latest:
            return
        self._next = time.monotonic() + self._every_s
        t = max(t for t, _ in self._latest.values())
        parts = ", ".join(f"{n} {100 * f:.1f} %" for n, (_, f) in sorted(self._latest.items()))
        print(f"mission {t} s: estimated coverage {parts}", flush=True)


def _agents_done(agents: Sequence[Child], supervisor: Supervisor) -> bool:
    """Every agent has exited and none will be started again."""
    return all(a.proc.poll() is not None and not supervisor.pending(a) for a in agents)


def _watch(pieces: _Pieces, stop: threading.Event, timeout_s: float | None, supervisor: Supervisor) -> int:
    """Wait for the mission to end, restarting what crashes; 0 when every agent finished, 1 on a failure
    (a piece that crashed once too often, a mavsim gone) or the timeout, 130 on Ctrl-C."""
    emu, agents = pieces.emulator, pieces.agents
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    emu_ended: float | None = None  # when the emulator ended of itself (every agent reported done)
    progress = _Progress(agents)
    while not stop.is_set():
        progress.poll()
        given_up = supervisor.tick(pieces.all)
        if given_up:
            supervisor.give_up(given_up)
            return 1
        if emu.proc.poll() == 0 and any(a.proc.poll() is None for a in agents):
            # Ending of itself (0) it saw every survey finished: the agents are writing their results.
            emu_ended = emu_ended if emu_ended is not None else time.monotonic()
            if time.monotonic() - emu_ended > _AGENT_WRITE_GRACE_S:
                print(f"error: the emulator exited ({emu.proc.returncode}); see {emu.log_path}", file=sys.stderr)
                return 1
        # A mavsim gone before its agent finished is a vehicle gone.
        gone = [m for m in pieces.mavsims if m.proc.poll() is not None
                and any(a.proc.poll() is None or supervisor.pending(a) for a in agents if a.name == m.name)]
        if report_exits(gone):
            return 1
        if _agents_done(agents, supervisor):
            # The emulator and the simulator end by themselves once every agent finished; give them time.
            ending = [c for c in pieces.all if c.role in ("emulator", "sim")]
            t_end = time.monotonic() + 15.0
            while time.monotonic() < t_end and any(c.proc.poll() is None for c in ending):
                time.sleep(0.05)
            return 0
        if deadline is not None and time.monotonic() > deadline:
            print(f"fleet up: --timeout {timeout_s:g} s reached; stopping", flush=True)
            return 1
        stop.wait(0.05)  # a crashed piece is seen (and started again) within this
    print("fleet up: stopping the fleet", flush=True)
    return 130


def _prepare(args: argparse.Namespace) -> _Launch:
    from fleet.config import load_config

    overrides = list(args.set)
    if args.time_scale is not None:
        overrides.append(f"runtime.time_scale={float(args.time_scale)!r}")
    cfg = load_config(args.config, overrides)
    if args.start_delay is None:
        args.start_delay = 4.0 if args.no_dashboard else 8.0
    if not 0 <= args.start_delay <= 600:
        raise ConfigError(f"--start-delay must be in [0, 600] s, got {args.start_delay}")
    if not 0 <= args.max_restarts <= 100:
        raise ConfigError(f"--max-restarts must be in [0, 100], got {args.max_restarts}")
    if not 0 <= args.restart_delay <= 600:
        raise ConfigError(f"--restart-delay must be in [0, 600] s, got {args.restart_delay}")
    out = process_kit.out_dir(args.out)
    assert out is not None
    if args.record is not None:
        rec = Path(args.record)
        if rec.exists():
            raise ConfigError(f"--record {rec} exists: a new mission needs a new file (move it, or choose another)")
        rec.resolve().parent.mkdir(parents=True, exist_ok=True)
    for stale in [*out.glob("agent_*"), *out.glob("sim*"), *out.glob("mavsim_*"), out / "traffic.json",
                  out / "result.json"]:
        stale.unlink(missing_ok=True)
    # A new launch is a new mission (a new epoch): the journals of the last one go with its results.
    shutil.rmtree(out / "journal", ignore_errors=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    credentials = _credentials(cfg, args.credentials, out)
    if not args.no_compile:
        _compile(str(args.config), overrides, out / "logs", env)
    return _Launch(cfg, str(args.config), tuple(overrides), out, time.time() + args.start_delay, args.verbose, env,
                   credentials)


_COMPILE_TIMEOUT_S: Final = 900.0  # wall s: a cold cache on a slow machine takes about a minute


def _compile(config: str, overrides: Sequence[str], logs: Path, env: dict[str, str]) -> None:
    """``fleet compile`` in a child process (log ``logs/compile.log``) before the epoch is fixed, so that no
    agent spends the first minute of the mission compiling its kernels; its one line printed. A failure is
    a warning, not an error: the agents would compile what they need themselves, late."""
    argv = ["compile", config]
    for o in overrides:
        argv += ["--set", o]
    child = start_child("compile", "compile", argv, logs, env)
    print(f"compile: the vehicle's kernels for this mission (pid {child.proc.pid}, log {child.log_path})", flush=True)
    deadline = time.monotonic() + _COMPILE_TIMEOUT_S
    try:
        while child.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        stop_all([child])  # at once when it has exited; Ctrl-C here stops it too
    lines = [process_kit.strip_time_prefix(raw) for raw in child.log_text().splitlines()]
    ready = [line for line in lines if line.startswith("kernels:")]
    if child.proc.returncode == 0 and ready:
        print(ready[-1], flush=True)
    else:
        code = child.proc.returncode
        why = f"exit {code}" if code is not None and code > 0 else f"stopped after {_COMPILE_TIMEOUT_S:g} s"
        print(f"warning: fleet compile failed ({why}, see {child.log_path}); the agents compile their kernels "
              "after mission time 0", flush=True)


def throwaway_credentials(cfg: Config, folder: Path) -> Path:
    """A new CA and one certificate per identity of ``cfg`` in ``folder`` (replacing what was there), naming
    the hosts of the router's and the dashboard's endpoints; ``folder``."""
    import shutil

    from fleet.certificate_authority import IssueSettings, issue_fleet_credentials
    from fleet.identities import fleet_identities

    rt = cfg.runtime
    hosts = {ep.split("/", 1)[1].rsplit(":", 1)[0] for ep in (rt.router_listen, rt.connect_endpoint)}
    hosts.add(rt.dashboard_host)
    hosts -= {"0.0.0.0", "::", ""}
    shutil.rmtree(folder, ignore_errors=True)
    names = [i.name for i in fleet_identities(cfg.vehicles, rt.operators)]
    issue_fleet_credentials(folder, names, IssueSettings(hosts=tuple(sorted(hosts)), days=30))
    return folder


def _credentials(cfg: Config, given: str | None, out: Path) -> str | None:
    """The credentials folder every piece is given (throwaway ones when none is); None without security."""
    if cfg.runtime.security == "none":
        print(process_kit.INSECURE_WARNING, flush=True)
        return None
    if given or cfg.runtime.credentials:
        return given or str(cfg.resolve(cfg.runtime.credentials))
    folder = throwaway_credentials(cfg, out / "credentials")
    print(f"credentials: a throwaway fleet CA and one certificate per identity in {folder} (mutual TLS)", flush=True)
    return str(folder)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    launch = _prepare(args)
    cfg, out = launch.cfg, launch.out
    simulated = mavsim_vehicles(cfg, all_mavlink=args.mavsim)
    pieces: _Pieces | None = None
    supervisor = Supervisor(RestartPolicy(max_restarts=args.max_restarts, first_delay_s=args.restart_delay))
    with process_kit.StopOnSignal() as sig:
        try:
            pieces = _Pieces(emulator=launch.start("emulator", "emulator", ["emulator", *launch.common()]))
            emu = pieces.emulator
            print(f"emulator: router {cfg.runtime.router_listen} (pid {emu.proc.pid}, log {emu.log_path})", flush=True)
            _start_pieces(launch, pieces, simulated, dashboard=not args.no_dashboard, record=args.record)
            print(f"mission time 0 in {max(0.0, launch.epoch - time.time()):.1f} s; Ctrl-C stops the fleet", flush=True)
            code = _watch(pieces, sig.event, args.timeout, supervisor)
        finally:
            if pieces is not None:
                stop_all(pieces.all)
    for c in pieces.all:
        if c.role != "dashboard" and c.proc.returncode not in (0, -signal.SIGINT, 130):
            print(f"{c.label}: exited with {c.proc.returncode} (see {c.log_path})", file=sys.stderr)
    result = merge_results(cfg, out, restarts=supervisor.restarts(pieces.all))
    print_summary(result, out)
    missing = result.distributed["missing_vehicles"] if result.distributed else []
    if missing:
        print(f"error: no results from {', '.join(missing)}", file=sys.stderr)
        code = code or 1
    return code
