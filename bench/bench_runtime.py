"""The distributed runtime against the clock: missed deadlines, arrival lateness and CPU per process.

For teams of 2, 4 and 8 (``configs/two_vehicles.toml`` widened to N side by side, as
:func:`bench.bench_fleet.team_config` builds it: each vehicle its own 200 m x 250 m workspace, 15 s slots
beyond two, modem rate 3 beyond four), ``fleet up --no-dashboard`` runs a short mission (``DURATION_S`` of
mission time) at increasing time scales, each piece its own OS process through the real Zenoh router. Per
scale:

* late setpoints: the simulator's ``late_guidance`` over its keyframes, all vehicles (a setpoint computed
  for an earlier keyframe than the one being stepped), and the simulator's measure of the agents'
  turnaround (frame published -> its setpoint received, wall ms, p95);
* the agents' global updates after arrivals (wall ms, mean), the cost that makes setpoints late;
* the emulator's arrival lateness (mission s after the due time: mean, p95, max) and the part that is its
  own scheduling (from the time it took the transmission, when that was after the due time);
* CPU of each process (user + system from ``/proc/<pid>/stat`` over the mission, % of one core);
* the highest scale with under 1 % late setpoints.

``--dashboard`` adds the dashboard process (its CPU too). Then the emulator alone under load:
``fleet emulator`` as its own process at a high time scale, a Zenoh client transmitting every vehicle's
packet at its slot start (no loss, 4 s slots), subscribed to every arrival: transmissions and copies per
wall second through the real router, the lateness of arrivals as the client receives them (wall ms after
the arrival time's wall time) and as the emulator itself reports it.

``--security mtls|none|both`` picks the fleet's security (default ``mtls``, the fleet's default: mutual TLS
with throwaway credentials ``fleet up`` makes, access control by identity, and the router reading its
access log); ``both`` runs every scale with and without it, alternating, so that both see the same load:
the cost of TLS on the highest time scale under 1 % late setpoints. The emulator-alone measurement runs
without TLS (one client plays every vehicle, which access by identity would not allow).

The machines are shared and noisy: each row records the load average it ran under.

Run from the repository root: ``python -m bench.bench_runtime [--teams 2 4 8] [--scales 5 10 20 40 80]
[--duration 600] [--dashboard] [--security both]``. Prints a table and writes ``bench/out/runtime.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.bench_fleet import team_config  # noqa: E402
from bench.common import machine_info  # noqa: E402
from fleet.config import Config, load_config  # noqa: E402
from vehicle_agent.sensor_curve import find_curve  # noqa: E402

TEAMS = (2, 4, 8)
SCALES = (5.0, 10.0, 20.0, 40.0, 80.0)
DURATION_S = 600.0
START_DELAY_S = 6.0
START_DELAY_PER_VEHICLE_S = 2.5  # beyond two: every agent imports GTSAM and loads its compiled kernels at once
THROUGHPUT_SCALES = (100.0, 400.0, 1000.0)  # runtime.time_scale is at most 1000
THROUGHPUT_WALL_S = 8.0
OUT = _ROOT / "bench" / "out" / "runtime.json"
_PID = re.compile(r"^(emulator|agent \S+|sim|dashboard): .*\(pid (\d+),")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux ``/proc``); None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _child_running(parent: int, piece: str) -> int | None:
    """The pid of the child of ``parent`` running ``commands.cli <piece>``, if any (Linux ``/proc``)."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"commands.cli" in argv and piece.encode() in argv:
            return int(d.name)
    return None


def _toml_value(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return json.dumps(str(v))


def _toml(data: dict[str, Any], prefix: str = "") -> str:
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict) and v is not None]
    out = (f"[{prefix}]\n" if prefix and scalars else "") + "".join(s + "\n" for s in scalars)
    for k, v in data.items():
        if isinstance(v, dict):
            out += "\n" + _toml(v, f"{prefix}.{k}" if prefix else k)
    return out


def write_config(cfg: Config, path: Path, **runtime: Any) -> Path:
    """``cfg`` as a TOML mission file (the sensor curve by absolute path), with ``runtime`` overrides."""
    data = dataclasses.asdict(cfg)
    data.pop("base_dir", None)
    if data["sensor"].get("csv_path"):
        data["sensor"]["csv_path"] = str(find_curve(data["sensor"]["csv_path"], Path(cfg.base_dir)).resolve())
    data["runtime"].update(runtime)
    path.write_text(_toml(data))
    load_config(path)  # the file must load as the same mission
    return path


# ------------------------------------------------------------------------------------------- fleet up


def start_delay_s(n: int) -> float:
    """Launch to mission start for a team of ``n``: 6 s, and 2.5 s more per vehicle beyond two (eight agents
    starting at once on two cores take about 20 s; a team not started by its epoch counts its first
    keyframes late)."""
    return START_DELAY_S + START_DELAY_PER_VEHICLE_S * max(0, n - 2)


def run_up(cfg_path: Path, scale: float, out: Path, *, dashboard: bool, timeout_s: float,
           start_delay: float = START_DELAY_S) -> dict[str, Any]:
    """One ``fleet up`` run, the mission starting ``start_delay`` s after launch; what it measured."""
    delay = start_delay + (4.0 if dashboard else 0.0)
    argv = [sys.executable, "-m", "commands.cli", "up", str(cfg_path), "--out", str(out), "--time-scale", repr(scale),
            "--start-delay", repr(delay), "--timeout", repr(timeout_s)]
    if not dashboard:
        argv.append("--no-dashboard")
    load0 = os.getloadavg()[0]
    t_launch = time.time()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=_ROOT)
    pids: dict[str, int] = {}
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = _PID.match(line)
            if m:
                pids[m.group(1)] = int(m.group(2))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    t_zero = t_launch + delay
    first: dict[str, tuple[float, float]] = {}
    last: dict[str, tuple[float, float]] = {}
    while proc.poll() is None:
        now = time.time()
        if dashboard and "dashboard" not in pids:  # the launcher prints its URL, not its pid
            pid = _child_running(proc.pid, "dashboard")
            if pid is not None:
                pids["dashboard"] = pid
        for role, pid in list(pids.items()):
            c = cpu_s(pid)
            if c is None:
                continue
            if now >= t_zero and role not in first:
                first[role] = (now, c)
            last[role] = (now, c)
        time.sleep(0.25)
    reader.join(timeout=10)
    cpu: dict[str, float] = {}
    for role, (w0, c0) in first.items():
        w1, c1 = last[role]
        if w1 > w0:
            cpu[role] = 100.0 * (c1 - c0) / (w1 - w0)
    result = json.loads((out / "result.json").read_text())
    frames = late = 0
    late_max = 0
    response_p95: list[float] = []
    arrivals_ms: list[float] = []
    complete = {}
    for name, v in result["vehicles"].items():
        sim = v["runtime"]["sim"] or {}
        frames += sim.get("frames", 0)
        late += sim.get("late_guidance", 0)
        by = sim.get("late_by_keyframes", {})
        late_max = max([late_max, *(int(k) for k in by)])
        resp = sim.get("timing_ms", {}).get("response")
        if resp:
            response_p95.append(resp["p95"])
        arr = v["runtime"].get("timing_ms", {}).get("arrivals")
        if arr:
            arrivals_ms.append(arr["mean"])
        complete[name] = v["complete"]
    emu = result.get("emulator", {})
    lat = emu.get("lateness_s", {})
    sched = emu.get("scheduling_lateness_s", {})
    agents = [c for role, c in cpu.items() if role.startswith("agent")]
    return {
        "scale": scale,
        "dashboard": dashboard,
        "rc": proc.returncode,
        "wall_s": time.time() - t_launch,
        "frames": frames,
        "late": late,
        "late_pct": 100.0 * late / frames if frames else None,
        "late_max_keyframes": late_max,
        "response_p95_ms": max(response_p95) if response_p95 else None,
        "arrival_update_mean_ms": float(np.mean(arrivals_ms)) if arrivals_ms else None,
        "arrival_lateness_s": {"mean": lat.get("mean"), "p95": lat.get("p95"), "max": lat.get("max")},
        "scheduling_lateness_s": {"mean": sched.get("mean"), "p95": sched.get("p95"), "max": sched.get("max")},
        "arrivals_due_on_receipt": emu.get("stats", {}).get("arrival_due_on_receipt", 0),
        "cpu_pct": dict(sorted(cpu.items())),
        "cpu_pct_agent_mean": float(np.mean(agents)) if agents else None,
        "complete": complete,
        "loadavg_1min_before": load0,
        "loadavg_1min_after": os.getloadavg()[0],
    }


def _highest_held(rows: list[dict[str, Any]]) -> float | None:
    """The highest scale below which every measured scale also held (under 1 % late, exit 0)."""
    held = None
    for r in rows:
        if r["late_pct"] is not None and r["late_pct"] < 1.0 and r["rc"] == 0:
            held = r["scale"]
        else:
            break
    return held


def sweep(
    n: int, scales: tuple[float, ...], duration_s: float, tmp: Path, *, dashboard: bool, securities: tuple[str, ...]
) -> list[dict[str, Any]]:
    """One sweep per security, the securities alternating at each scale (so both see the same load)."""
    rows: dict[str, list[dict[str, Any]]] = {sec: [] for sec in securities}
    for scale in scales:
        for sec in securities:
            cfg = team_config(n, comms=True, duration_s=duration_s)
            scheme = "tls" if sec == "mtls" else "tcp"
            path = write_config(cfg, tmp / f"team_{n}_{sec}.toml", router_listen=f"{scheme}/127.0.0.1:{free_port()}",
                                dashboard_port=free_port(), fleet_id=f"bench{n}", security=sec)
            timeout = 3.0 * duration_s / scale + 60.0
            row = run_up(path, scale, tmp / f"up_{n}_{scale:g}_{sec}", dashboard=dashboard, timeout_s=timeout,
                         start_delay=start_delay_s(n))
            row["vehicles"], row["security"] = n, sec
            rows[sec].append(row)
            print(f"  N={n} {scale:g}x {sec}: late {row['late_pct']:.2f} %, emulator lateness p95 "
                  f"{row['arrival_lateness_s']['p95']:.3f} s, CPU {row['cpu_pct']}", flush=True)
    return [{"vehicles": n, "dashboard": dashboard, "security": sec, "rows": r,
             "highest_scale_under_1pct_late": _highest_held(r)} for sec, r in rows.items()]


# ------------------------------------------------------------------------------------ emulator alone


def emulator_throughput(n: int, scale: float, tmp: Path) -> dict[str, Any]:
    """``fleet emulator`` at ``scale``; a client sends each slot owner's packet at its slot start."""
    from fleet.clock import ScaledClock
    from fleet.keys import FleetKeys
    from fleet.transport.port import TransportError
    from fleet.transport.zenoh_config import tool_config
    from fleet.transport.zenoh_transport import ZenohTransport
    from fleet.wire import codec as tc
    from fleet.wire import messages as msgs

    cfg = team_config(n, comms=True, duration_s=DURATION_S)
    cfg = dataclasses.replace(cfg, channel=dataclasses.replace(
        cfg.channel, loss_model="none", loss_probability=0.0, tdma_slot_s=4.0, guard_s=0.5, overhead_s=0.5, rate=1))
    ep = f"tcp/127.0.0.1:{free_port()}"
    path = write_config(cfg, tmp / f"emu_{n}.toml", router_listen=ep, fleet_id=f"emu{n}", time_scale=scale,
                        security="none")
    epoch = time.time() + 3.0
    out = tmp / f"emu_{n}_{scale:g}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "commands.cli", "emulator", "--config", str(path), "--epoch", repr(epoch), "--out",
         str(out), "--no-exit-when-done"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=_ROOT,
    )
    keys = FleetKeys(f"emu{n}")
    clock = ScaledClock(scale, epoch)
    names = list(cfg.vehicles)
    lock = threading.Lock()
    late_ms: list[float] = []
    got = {"rx": 0, "reports": 0, "refused": 0}

    def on_rx(key: str, payload: bytes) -> None:
        wall = time.time()
        msg = tc.decode(payload)
        with lock:
            if isinstance(msg, msgs.AcousticRx):
                got["rx"] += 1
                late_ms.append(1000.0 * (wall - clock.wall_time_of(msg.arrival_time_s)))
            elif isinstance(msg, msgs.TxReport):
                got["reports"] += 1
                got["refused"] += 0 if msg.accepted else 1

    client: ZenohTransport | None = None
    deadline = time.monotonic() + 30.0
    while client is None:
        try:
            client = ZenohTransport(tool_config(router=ep, timeout_ms=1000, shared_memory=False), name="bench")
            client.start()
        except TransportError:
            client = None
            if time.monotonic() > deadline:
                proc.kill()
                raise
            time.sleep(0.2)
    sent = 0
    try:
        for v in names:
            client.subscribe(keys.acoustic_rx(v), on_rx)
        payload = bytes(16 + 24 * (n - 1))
        slot_s = cfg.channel.tdma_slot_s
        k = max(1, int(clock.now_s() / slot_s) + 2)
        c0 = None
        w_start = w_end = 0.0
        while True:
            t_slot = k * slot_s
            if not clock.sleep_until(t_slot):
                break
            if c0 is None:
                c0, w_start = cpu_s(proc.pid), time.time()
            owner = names[k % len(names)]
            msg = msgs.AcousticTx(payload=payload, send_time_s=t_slot, seq=k)
            client.publish(keys.acoustic_tx(owner), tc.encode(msg), reliable=True)
            sent += 1
            k += 1
            w_end = time.time()
            if w_end - w_start >= THROUGHPUT_WALL_S:
                break
        time.sleep(1.0)
        c1 = cpu_s(proc.pid)
        w_cpu = time.time() - w_start
    finally:
        client.close()
        proc.send_signal(2)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    summary = json.loads((out / "traffic.json").read_text())
    router = summary["router"]
    with lock:
        lat = np.array(late_ms)
        rx, reports, refused = got["rx"], got["reports"], got["refused"]
    span = max(w_end - w_start, 1e-9)
    return {
        "vehicles": n,
        "scale": scale,
        "offered_tx_per_s": scale / cfg.channel.tdma_slot_s,
        "tx_sent": sent,
        "tx_reports": reports,
        "tx_refused": refused,
        "tx_per_s": reports / span,
        "copies_received": rx,
        "copies_per_s": rx / span,
        "client_lateness_ms": {
            "mean": float(lat.mean()) if len(lat) else None,
            "p95": float(np.percentile(lat, 95)) if len(lat) else None,
            "max": float(lat.max()) if len(lat) else None,
        },
        "emulator_scheduling_lateness_ms": {k: 1000.0 * v / scale for k, v in router["scheduling_lateness_s"].items()},
        "emulator_cpu_pct": 100.0 * (c1 - c0) / w_cpu if c0 is not None and c1 is not None else None,
        "loadavg_1min": os.getloadavg()[0],
    }


# ------------------------------------------------------------------------------------------- main


def _fmt(x: float | None, spec: str) -> str:
    return format(x, spec) if x is not None else "-"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teams", type=int, nargs="+", default=list(TEAMS))
    p.add_argument("--scales", type=float, nargs="+", default=list(SCALES))
    p.add_argument("--duration", type=float, default=DURATION_S, help="mission seconds per run")
    p.add_argument("--dashboard", action="store_true", help="run the dashboard too")
    p.add_argument("--no-throughput", action="store_true", help="skip the emulator-alone measurement")
    p.add_argument("--throughput-only", action="store_true", help="only the emulator-alone measurement")
    p.add_argument("--security", choices=["mtls", "none", "both"], default="mtls",
                   help="the fleet's security; both: each scale with and without, alternating")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    securities = ("mtls", "none") if args.security == "both" else (args.security,)
    sweeps = []
    throughput = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for n in [] if args.throughput_only else args.teams:
            print(f"N = {n}{' with the dashboard' if args.dashboard else ''}:", flush=True)
            sweeps.extend(sweep(n, tuple(args.scales), args.duration, tmp, dashboard=args.dashboard,
                                securities=securities))
        if not args.no_throughput:
            for n in args.teams:
                for scale in THROUGHPUT_SCALES:
                    throughput.append(emulator_throughput(n, scale, tmp))
    print()
    print(f"{'N':>2} {'sec':>4} {'scale':>6} {'late %':>7} {'max kf':>6} {'resp p95':>9} {'update':>7} "
          f"{'arr mean':>9} {'arr p95':>8} {'arr max':>8} {'sched p95':>9} {'CPU emu':>8} {'CPU sim':>8} "
          f"{'CPU agent':>9} {'CPU dash':>8} {'load':>5}")
    for s in sweeps:
        for r in s["rows"]:
            c = r["cpu_pct"]
            print(f"{r['vehicles']:>2} {r['security']:>4} {r['scale']:>6g} {_fmt(r['late_pct'], '7.2f')} {r['late_max_keyframes']:>6} "
                  f"{_fmt(r['response_p95_ms'], '9.1f')} {_fmt(r['arrival_update_mean_ms'], '7.1f')} "
                  f"{_fmt(r['arrival_lateness_s']['mean'], '9.3f')} {_fmt(r['arrival_lateness_s']['p95'], '8.3f')} "
                  f"{_fmt(r['arrival_lateness_s']['max'], '8.3f')} {_fmt(r['scheduling_lateness_s']['p95'], '9.3f')} "
                  f"{_fmt(c.get('emulator'), '8.1f')} {_fmt(c.get('sim'), '8.1f')} "
                  f"{_fmt(r['cpu_pct_agent_mean'], '9.1f')} {_fmt(c.get('dashboard'), '8.1f')} "
                  f"{r['loadavg_1min_before']:>5.1f}")
        print(f"   N = {s['vehicles']}, {s['security']}: highest scale with under 1 % late: "
              f"{s['highest_scale_under_1pct_late']}")
    if throughput:
        print()
        print(f"{'N':>2} {'scale':>6} {'offered/s':>9} {'tx/s':>7} {'copies/s':>8} {'late mean ms':>12} "
              f"{'late p95 ms':>11} {'late max ms':>11} {'sched p95 ms':>12} {'CPU emu':>8} {'refused':>7}")
        for t in throughput:
            cl, sc = t["client_lateness_ms"], t["emulator_scheduling_lateness_ms"]
            print(f"{t['vehicles']:>2} {t['scale']:>6g} {t['offered_tx_per_s']:>9.0f} {t['tx_per_s']:>7.1f} "
                  f"{t['copies_per_s']:>8.1f} {_fmt(cl['mean'], '12.2f')} {_fmt(cl['p95'], '11.2f')} "
                  f"{_fmt(cl['max'], '11.2f')} {_fmt(sc.get('p95'), '12.2f')} {_fmt(t['emulator_cpu_pct'], '8.1f')} "
                  f"{t['tx_refused']:>7}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "machine": machine_info(),
        "command": "python -m bench.bench_runtime " + " ".join(argv if argv is not None else sys.argv[1:]),
        "duration_s": args.duration,
        "sweeps": sweeps,
        "emulator_throughput": throughput,
    }, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
