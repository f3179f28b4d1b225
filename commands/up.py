"""``fleet up``: the whole fleet as separate OS processes on this machine, then its results.

Starts, each as its own process (``python -m commands.cli <piece> ...``) in its own process group with its
output in ``OUT/logs/<piece>.log``: the channel emulator (with the Zenoh router), one ``fleet mavsim`` per
MAVLink vehicle to simulate (``mavsim = true`` in its ``mavlink`` table, or every MAVLink vehicle with
``--mavsim``; it serves the vehicle's endpoint, which must be on this machine), one agent per vehicle,
the simulator (when a vehicle has ``driver = "sim"``) and the dashboard (unless ``--no-dashboard``, and
only when the dashboard is installed). Every piece gets the same config, overrides and mission epoch
(``--epoch``: a few seconds ahead, so that all are up by mission time 0; a mavsim's simulated time is
that mission time). It prints one line per process with where it runs.

The mission ends when every agent has exited (each exits when its survey is finished); the simulator and
the emulator then end by themselves, and the mavsims and the dashboard are stopped. A mavsim that exits
before its agent is an error (its vehicle is gone), as an agent that fails is. Ctrl-C (or SIGTERM) stops everything
early. Stopping a process: SIGINT to its group, then SIGTERM, then SIGKILL, each after a timeout. No child
outlives the launcher even if the launcher is killed: each child asks the kernel for SIGTERM when its
parent dies (``PR_SET_PDEATHSIG``).

Finally it writes ``OUT/result.json``, with the same per-vehicle fields as ``fleet run`` (``path_length_m``,
``duration_s``, ``complete``, ``estimate``, ``truth``, the core's counters, ``final_position_error_m``)
plus ``acomms`` and a top-level ``traffic`` block from the emulator; each vehicle's pictures; and keeps
the pieces' own files (``traffic.json``, ``sim.json``, ``agent_<name>.json``, ``mavsim_<name>.csv``, ...).
The ground truth of a vehicle run by ``fleet mavsim`` comes from its truth log and the recording intervals
its agent's driver noted (:mod:`simulation.mavsim_truth`); a real vehicle has none.

Concurrency: one thread; it only starts, watches and signals processes and reads their files.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from fleet import process_kit
from fleet.config import Config
from fleet.errors import ConfigError, FleetError
from fleet.mavlink.endpoint import parse_endpoint

__all__ = ["Child", "main", "mavsim_args", "mavsim_vehicles", "merge_results", "stop_all"]

_PR_SET_PDEATHSIG = 1
_AGENT_WRITE_GRACE_S = 30.0  # wall s an agent may still run after the emulator saw every survey finished


def _die_with_parent(parent_pid: int) -> None:
    """In the child, before exec: SIGTERM when the launcher dies (and exit now if it already has)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the launcher's own shutdown still stops its children
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


@dataclass
class Child:
    """One started piece of the fleet."""

    role: str
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    log: IO[bytes]

    @property
    def label(self) -> str:
        return self.role if self.role == self.name else f"{self.role} {self.name}"

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def last_line(self) -> str:
        return (self.log_text().strip().splitlines() or ["(no output)"])[-1]


def _report_exits(children: Sequence[Child]) -> bool:
    """One error line per child that exited when it should not have; True if there was any."""
    for c in children:
        print(f"error: {c.label} exited with {c.proc.returncode}: {c.last_line()}", file=sys.stderr)
    return bool(children)


def _start(role: str, name: str, argv: list[str], logs: Path, env: dict[str, str]) -> Child:
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / (f"{role}.log" if role == name else f"{role}_{name}.log")
    log = log_path.open("wb")
    parent = os.getpid()
    proc = subprocess.Popen(
        [sys.executable, "-m", "commands.cli", *argv],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=env,
        start_new_session=True,  # its own process group: Ctrl-C reaches the launcher only, which then stops it
        preexec_fn=lambda: _die_with_parent(parent),
    )
    return Child(role, name, proc, log_path, log)


def _signal_group(child: Child, sig: int) -> None:
    try:
        os.killpg(child.proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_all(children: Sequence[Child], *, grace_s: float = 10.0, term_s: float = 5.0) -> None:
    """SIGINT to every running child's group, then SIGTERM after ``grace_s``, then SIGKILL after ``term_s``."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, term_s), (signal.SIGKILL, 5.0)):
        running = [c for c in children if c.proc.poll() is None]
        if not running:
            break
        for c in running:
            _signal_group(c, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in running):
            time.sleep(0.05)
    for c in children:  # reap, and take down anything left in the groups
        if c.proc.poll() is None:
            c.proc.wait(timeout=5.0)
        _signal_group(c, signal.SIGKILL)
        c.log.close()


def _wait_for_line(child: Child, prefix: str, timeout_s: float) -> str | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in child.log_text().splitlines():
            if line.startswith(prefix):
                return line[len(prefix) :].strip()
        if child.proc.poll() is not None:
            return None
        time.sleep(0.1)
    return None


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
    ``--out udpout:H:P`` (H = 127.0.0.1 for any address); the agent's ``udpout:H:P`` is mavsim's
    ``--listen udpin:H:P``."""
    m = cfg.vehicles[name].mavlink
    ep = parse_endpoint(m.endpoint)
    if ep.kind == "tcp":
        link = ["--listen", f"tcp:{ep.host}:{ep.port}"]
    elif ep.kind == "udpin":
        host = "127.0.0.1" if ep.host in ("", "0.0.0.0", "::") else ep.host
        link = ["--listen", "none", "--out", f"udpout:{host}:{ep.port}"]
    else:
        link = ["--listen", f"udpin:{ep.host}:{ep.port}"]
    return ["--vehicle", name, *link, "--time-scale", repr(cfg.runtime.time_scale), "--system-id", str(m.system_id),
            "--origin", f"{m.origin_lat_deg!r},{m.origin_lon_deg!r}"]


# ------------------------------------------------------------------------------------------- results


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _mavsim_truth(cfg: Config, name: str, truth_log: Path, agent: dict[str, Any]) -> Any:
    """The ground truth of a MAVLink vehicle simulated by ``fleet mavsim`` (a :class:`MavsimTruth`), or None
    without its truth log."""
    from simulation.mavsim_truth import mavsim_truth

    if not truth_log.exists():
        return None
    stats = agent.get("driver_stats") or {}
    recording = stats.get("recording_s") if isinstance(stats, dict) else None
    try:
        return mavsim_truth(cfg, name, truth_log, recording if isinstance(recording, list) else [],
                            float(agent["final_belief"]["t_s"]))
    except OSError as exc:
        print(f"warning: {truth_log} cannot be read: {exc}", file=sys.stderr)
        return None


def merge_results(cfg: Config, out: Path, *, pictures: bool = True) -> dict[str, Any]:
    """``result.json`` of a distributed run from the pieces' files in ``out`` (and the pictures)."""
    from commands.pictures import save_map_png, save_tracks_png
    from simulation.runner import result_header
    from vehicle_agent.workspace import Workspace

    sim = _load_json(out / "sim.json") or {"vehicles": {}}
    traffic = _load_json(out / "traffic.json")
    vehicles: dict[str, Any] = {}
    missing: list[str] = []
    for name, v in cfg.vehicles.items():
        agent = _load_json(out / f"agent_{name}.json")
        if agent is None:
            missing.append(name)
            continue
        core = dict(agent["summary"])
        entry: dict[str, Any] = {"duration_s": core.pop("duration_s"), "complete": core.pop("complete")}
        entry["estimate"] = core.pop("estimate")
        s = sim["vehicles"].get(name)
        truth_npz = out / f"sim_{name}.npz"
        truth_log = out / f"mavsim_{name}.csv"
        track: np.ndarray[Any, Any] | None = None
        truth_grid: np.ndarray[Any, Any] | None = None
        mavsim = _mavsim_truth(cfg, name, truth_log, agent) if v.driver == "mavlink" else None
        fb = agent["final_belief"]
        if s is not None and truth_npz.exists():
            with np.load(truth_npz) as z:
                track, truth_grid = z["track"], z["truth_confidence"]
            entry["path_length_m"] = s["path_length_m"]
            entry["truth"] = s["truth"]
            ft = s["final_truth"]
            err = math.hypot(fb["east_m"] - ft["east_m"], fb["north_m"] - ft["north_m"])
        elif mavsim is not None:  # simulated by fleet mavsim: its truth log
            track, truth_grid = mavsim.track, mavsim.confidence
            entry["path_length_m"] = mavsim.path_length_m
            entry["truth"] = {"fraction_covered": mavsim.fraction_covered, "mean_confidence": mavsim.mean_confidence}
            err = math.hypot(fb["east_m"] - mavsim.final_east_m, fb["north_m"] - mavsim.final_north_m)
        else:  # a real vehicle: no ground truth; the path is the estimated one
            entry["path_length_m"] = agent["est_path_m"]
            entry["truth"] = None
            err = None
        entry = {"path_length_m": entry.pop("path_length_m"), **entry}
        entry.update(core)
        entry["final_position_error_m"] = err
        entry["acomms"] = agent["acomms"]
        entry["runtime"] = {
            "driver": agent["driver"],
            "finished": agent["finished"],
            **agent["runtime"],
            "driver_stats": agent["driver_stats"],
            "sim": s["stats"] if s is not None else None,
        }
        if mavsim is not None:
            entry["runtime"]["mavsim"] = {"truth_log": truth_log.name, "rows": mavsim.rows, "bad_rows": mavsim.bad_rows}
        vehicles[name] = entry
        if pictures:
            ws = Workspace.from_polygon(v.polygon, cfg.coverage.cell_m)
            with np.load(out / f"agent_{name}_coverage.npz") as z:
                prob = z["prob_covered"]
            est = entry["estimate"]
            save_map_png(
                prob, ws, out / f"{name}_estimate_coverage.png", vmin=0.0, vmax=1.0,
                title=f"{name} estimated P(W ≥ w_th): covered {est['fraction_covered']:.3f}, "
                f"mean conf {est['mean_confidence']:.3f}",
                label="P(W ≥ w_th)",
            )
            if truth_grid is not None and entry["truth"] is not None:
                t = entry["truth"]
                save_map_png(
                    truth_grid, ws, out / f"{name}_truth_coverage.png",
                    title=f"{name} ground truth: covered {t['fraction_covered']:.3f}, mean conf {t['mean_confidence']:.3f}",
                    label="true confidence",
                )
            fixes = np.array(agent["fixes"], dtype=np.float64).reshape(-1, 2)
            save_tracks_png(
                ws, out / f"{name}_tracks.png",
                true_track=track[:, 1:] if track is not None else np.zeros((0, 2)),
                estimated_track=np.array(agent["est_track"], dtype=np.float64).reshape(-1, 2),
                planned=agent["planned"], gps_fixes=fixes if len(fixes) else None,
                title=f"{name}: {cfg.mission.planner} planner (fleet up)",
            )
    result: dict[str, Any] = {
        **result_header(cfg),
        "distributed": {"time_scale": cfg.runtime.time_scale, "missing_vehicles": missing},
        "vehicles": vehicles,
    }
    if traffic is not None:
        result["traffic"] = traffic["traffic"]
        result["emulator"] = traffic.get("router", {})
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


# ------------------------------------------------------------------------------------------- main


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet up", description="The whole fleet as separate processes: emulator, agents, simulator, dashboard."
    )
    p.add_argument("config", help="mission TOML file")
    p.add_argument("--out", default="runs/up", help="output folder (default runs/up)")
    p.add_argument("--time-scale", type=float, help="mission seconds per wall second (default runtime.time_scale)")
    p.add_argument("--no-dashboard", action="store_true", help="do not start the dashboard")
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
    p.add_argument("-v", "--verbose", action="store_true", help="pieces log at INFO level")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from fleet.config import load_config

    args = _parser().parse_args(argv)
    overrides = list(args.set)
    if args.time_scale is not None:
        overrides.append(f"runtime.time_scale={float(args.time_scale)!r}")
    cfg = load_config(args.config, overrides)
    simulated = mavsim_vehicles(cfg, all_mavlink=args.mavsim)
    if args.start_delay is None:
        args.start_delay = 4.0 if args.no_dashboard else 8.0
    if not 0 <= args.start_delay <= 600:
        raise FleetError(f"--start-delay must be in [0, 600] s, got {args.start_delay}")
    out = process_kit.out_dir(args.out)
    assert out is not None
    for stale in [*out.glob("agent_*"), *out.glob("sim*"), *out.glob("mavsim_*"), out / "traffic.json",
                  out / "result.json"]:
        stale.unlink(missing_ok=True)
    logs = out / "logs"
    epoch = time.time() + args.start_delay
    common = ["--config", str(args.config), "--epoch", repr(epoch), "--out", str(out)]
    for o in overrides:
        common += ["--set", o]
    if args.verbose:
        common.append("-v")
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    rt = cfg.runtime
    children: list[Child] = []
    code = 0
    with process_kit.StopOnSignal() as sig:
        try:
            emu = _start("emulator", "emulator", ["emulator", *common], logs, env)
            children.append(emu)
            print(f"emulator: router {rt.router_listen} (pid {emu.proc.pid}, log {emu.log_path})", flush=True)
            mavsims: list[Child] = []
            for name in simulated:
                truth_log = out / f"mavsim_{name}.csv"
                argv = ["mavsim", "--config", str(args.config), "--epoch", repr(epoch), *mavsim_args(cfg, name),
                        "--router", process_kit.router_endpoint(cfg, None), "--truth-log", str(truth_log)]
                for o in overrides:
                    argv += ["--set", o]
                m = _start("mavsim", name, argv, logs, env)
                mavsims.append(m)
                children.append(m)
            for m in mavsims:
                where = _wait_for_line(m, f"mavsim {m.name}:", 30.0)
                if where is None:
                    raise FleetError(f"mavsim {m.name} did not start: {m.last_line()} (see {m.log_path})")
                print(f"mavsim {m.name}: {where} (pid {m.proc.pid}, log {m.log_path})", flush=True)
            agents: list[Child] = []
            for name in cfg.vehicles:
                a = _start("agent", name, ["agent", *common, "--vehicle", name], logs, env)
                agents.append(a)
                children.append(a)
                v = cfg.vehicles[name]
                where = "simulated" if v.driver == "sim" else f"MAVLink {v.mavlink.endpoint}"
                if name in simulated:
                    where += " (fleet mavsim)"
                print(f"agent {name}: {where} vehicle (pid {a.proc.pid}, log {a.log_path})", flush=True)
            if any(v.driver == "sim" for v in cfg.vehicles.values()):
                s = _start("sim", "sim", ["sim", *common], logs, env)
                children.append(s)
                print(f"sim: {rt.time_scale:g}x real time (pid {s.proc.pid}, log {s.log_path})", flush=True)
            dash: Child | None = None
            if not args.no_dashboard:
                import importlib.util

                if importlib.util.find_spec("shoreside.dashboard_process") is None:
                    print("dashboard: not installed (shoreside.dashboard_process); running without it", flush=True)
                else:
                    dash_argv = ["dashboard", "--config", str(args.config)]
                    for o in overrides:
                        dash_argv += ["--set", o]
                    dash = _start("dashboard", "dashboard", dash_argv, logs, env)
                    children.append(dash)
                    url = _wait_for_line(dash, "dashboard:", 30.0)
                    if url is None:
                        print(f"dashboard: did not start (see {dash.log_path})", flush=True)
                    else:
                        print(f"dashboard: {url}", flush=True)
            print(f"mission time 0 in {max(0.0, epoch - time.time()):.1f} s; Ctrl-C stops the fleet", flush=True)
            deadline = None if args.timeout is None else time.monotonic() + args.timeout
            emu_ended: float | None = None  # when the emulator ended of itself (every agent reported done)
            while not sig.event.is_set():
                if emu.proc.poll() is not None and any(a.proc.poll() is None for a in agents):
                    # Ending of itself (0) it saw every survey finished: the agents are writing their results.
                    emu_ended = emu_ended if emu_ended is not None else time.monotonic()
                    if emu.proc.returncode != 0 or time.monotonic() - emu_ended > _AGENT_WRITE_GRACE_S:
                        print(f"error: the emulator exited ({emu.proc.returncode}); see {emu.log_path}",
                              file=sys.stderr)
                        code = 2
                        break
                # A mavsim gone before its agent finished is a vehicle gone; a failed agent a vehicle lost.
                gone = [m for m in mavsims if m.proc.poll() is not None
                        and any(a.proc.poll() is None for a in agents if a.name == m.name)]
                if _report_exits(gone + [a for a in agents if a.proc.poll() not in (None, 0)]):
                    code = 2
                    break
                if all(a.proc.poll() is not None for a in agents):
                    break
                if deadline is not None and time.monotonic() > deadline:
                    print(f"fleet up: --timeout {args.timeout:g} s reached; stopping", flush=True)
                    code = 3
                    break
                sig.event.wait(0.2)
            if sig.event.is_set():
                print("fleet up: stopping the fleet", flush=True)
                code = 130
            # The emulator and the simulator end by themselves once every agent finished; give them time.
            others = [c for c in children if c.role in ("emulator", "sim")]
            t_end = time.monotonic() + 15.0
            while code == 0 and time.monotonic() < t_end and any(c.proc.poll() is None for c in others):
                time.sleep(0.05)
        finally:
            stop_all(children)
    for c in children:
        if c.role != "dashboard" and c.proc.returncode not in (0, -signal.SIGINT, 130):
            print(f"{c.label}: exited with {c.proc.returncode} (see {c.log_path})", file=sys.stderr)
    result = merge_results(cfg, out)
    for name, v in result["vehicles"].items():
        truth = v["truth"]
        truth_text = (
            f"truth covered {truth['fraction_covered']:.3f} (mean {truth['mean_confidence']:.3f})" if truth else "no truth"
        )
        print(
            f"{name}: path {v['path_length_m']:.0f} m, {v['duration_s']:.0f} s; estimate covered "
            f"{v['estimate']['fraction_covered']:.3f}; {truth_text}; complete: {v['complete']}; "
            f"GPS fixes {v.get('gps_fixes', 0)}; acomms sent {v['acomms']['sent']} received {v['acomms']['received']}"
        )
    if "traffic" in result:
        tr = result["traffic"]
        print(
            f"traffic: {tr['transmitted']} transmissions, {tr['sent']} copies, delivered {tr['delivered']}, "
            f"dropped {sum(tr['dropped'].values())} ({', '.join(f'{k} {n}' for k, n in tr['dropped'].items()) or 'none'})"
        )
    print(f"results: {out / 'result.json'}")
    if result["distributed"]["missing_vehicles"]:
        print(f"error: no results from {', '.join(result['distributed']['missing_vehicles'])}", file=sys.stderr)
        code = code or 2
    return code
