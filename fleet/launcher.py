"""``fleet up``: the whole fleet as separate OS processes on this machine, then its results.

Starts, each as its own process (``python -m fleet.cli <piece> ...``) in its own process group with its
output in ``OUT/logs/<piece>.log``: the channel emulator (with the Zenoh router), one agent per vehicle,
the simulator (when a vehicle has ``driver = "sim"``) and the dashboard (unless ``--no-dashboard``, and
only when the dashboard is installed). Every piece gets the same config, overrides and mission epoch
(``--epoch``: a few seconds ahead, so that all are up by mission time 0). It prints one line per process
with where it runs.

The mission ends when every agent has exited (each exits when its survey is finished); the simulator and
the emulator then end by themselves, and the dashboard is stopped. Ctrl-C (or SIGTERM) stops everything
early. Stopping a process: SIGINT to its group, then SIGTERM, then SIGKILL, each after a timeout. No child
outlives the launcher even if the launcher is killed: each child asks the kernel for SIGTERM when its
parent dies (``PR_SET_PDEATHSIG``).

Finally it writes ``OUT/result.json``, with the same per-vehicle fields as ``fleet run`` (``path_length_m``,
``duration_s``, ``complete``, ``estimate``, ``truth``, the core's counters, ``final_position_error_m``)
plus ``acomms`` and a top-level ``traffic`` block from the emulator; each vehicle's pictures; and keeps
the pieces' own files (``traffic.json``, ``sim.json``, ``agent_<name>.json``, ...).

Concurrency: one thread; it only starts, watches and signals processes and reads their files.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from fleet import runtime
from fleet.config import Config
from fleet.errors import FleetError

__all__ = ["Child", "main", "merge_results", "stop_all"]

_PR_SET_PDEATHSIG = 1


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


def _start(role: str, name: str, argv: list[str], logs: Path, env: dict[str, str]) -> Child:
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / (f"{role}.log" if role == name else f"{role}_{name}.log")
    log = log_path.open("wb")
    parent = os.getpid()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", *argv],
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


# ------------------------------------------------------------------------------------------- results


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def merge_results(cfg: Config, out: Path, *, pictures: bool = True) -> dict[str, Any]:
    """``result.json`` of a distributed run from the pieces' files in ``out`` (and the pictures)."""
    from fleet.plots import save_map_png, save_tracks_png
    from fleet.runner import result_header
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
        track: np.ndarray[Any, Any] | None = None
        truth_grid: np.ndarray[Any, Any] | None = None
        if s is not None and truth_npz.exists():
            with np.load(truth_npz) as z:
                track, truth_grid = z["track"], z["truth_confidence"]
            entry["path_length_m"] = s["path_length_m"]
            entry["truth"] = s["truth"]
            fb, ft = agent["final_belief"], s["final_truth"]
            err = math.hypot(fb["east_m"] - ft["east_m"], fb["north_m"] - ft["north_m"])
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
    if args.start_delay is None:
        args.start_delay = 4.0 if args.no_dashboard else 8.0
    if not 0 <= args.start_delay <= 600:
        raise FleetError(f"--start-delay must be in [0, 600] s, got {args.start_delay}")
    out = runtime.out_dir(args.out)
    assert out is not None
    for stale in [*out.glob("agent_*"), *out.glob("sim*"), out / "traffic.json", out / "result.json"]:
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
    with runtime.StopOnSignal() as sig:
        try:
            emu = _start("emulator", "emulator", ["emulator", *common], logs, env)
            children.append(emu)
            print(f"emulator: router {rt.router_listen} (pid {emu.proc.pid}, log {emu.log_path})", flush=True)
            agents: list[Child] = []
            for name in cfg.vehicles:
                a = _start("agent", name, ["agent", *common, "--vehicle", name], logs, env)
                agents.append(a)
                children.append(a)
                v = cfg.vehicles[name]
                where = "simulated" if v.driver == "sim" else f"MAVLink {v.mavlink.endpoint}"
                print(f"agent {name}: {where} vehicle (pid {a.proc.pid}, log {a.log_path})", flush=True)
            if any(v.driver == "sim" for v in cfg.vehicles.values()):
                s = _start("sim", "sim", ["sim", *common], logs, env)
                children.append(s)
                print(f"sim: {rt.time_scale:g}x real time (pid {s.proc.pid}, log {s.log_path})", flush=True)
            dash: Child | None = None
            if not args.no_dashboard:
                import importlib.util

                if importlib.util.find_spec("shoreside.dashboard") is None:
                    print("dashboard: not installed (shoreside.dashboard); running without it", flush=True)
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
            while not sig.event.is_set():
                if emu.proc.poll() is not None and any(a.proc.poll() is None for a in agents):
                    print(f"error: the emulator exited ({emu.proc.returncode}); see {emu.log_path}", file=sys.stderr)
                    code = 2
                    break
                failed = [a for a in agents if a.proc.poll() not in (None, 0)]
                if failed:
                    for a in failed:
                        last = (a.log_text().strip().splitlines() or ["(no output)"])[-1]
                        print(f"error: agent {a.name} exited with {a.proc.returncode}: {last}", file=sys.stderr)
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
            f"acomms sent {v['acomms']['sent']} received {v['acomms']['received']}"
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
