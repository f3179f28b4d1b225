"""End-to-end cost of the dashboard: agent publish -> browser receive latency, bytes/s to a browser, CPU.

For 2 and 4 vehicles: a synthetic fleet (``simulation.synthetic_fleet``: the real channel emulator on
loopback Zenoh, each vehicle's own core building its map, at the config's time scale of 10) publishes
maps at ``[runtime].map_rate_hz`` (1 Hz per vehicle), pose graphs, plans, status, truth and acoustic
traffic; ``fleet dashboard`` runs as its own process; Debian's chromium (Python playwright) opens it.

* latency: from the moment a vehicle's peer published a map to the moment the browser's websocket
  received the render pass that carries it (the image, then the mission table naming that map's time,
  which is what is matched); p50 and p95 over every map received in the window. It includes the
  dashboard's rate limits (a render pass every 100 ms; a map per vehicle at most once per
  ``1 / map_rate_hz``) and playwright's own frame reporting (of the order of a millisecond).
* bytes/s: websocket payload bytes received by the one browser.
* CPU: user + system time of the dashboard process over the window, in % of one core.

Stalled browsers (``--stalled``): ``fleet up`` with the two-vehicle mission (emulator, simulator, two
agents and the dashboard as separate processes) for ``STALL_WINDOW_S`` wall seconds at a time scale of
``STALL_TIME_SCALE``, three ways: no browser; one chromium page reading; three browsers that open the
websocket and never read (``tests/browser/dashboard_helpers.StalledClient``) plus one chromium page
closed a few seconds in. Per run: each agent's telemetry publications per wall second and the
simulator's late setpoints (``late_guidance`` / keyframes stepped), and the dashboard's CPU and memory.

Run from the repository root: ``python -m bench.bench_dashboard [--stalled]`` (needs chromium at
``$FLEET_CHROMIUM`` or ``/usr/bin/chromium``). Prints a table and writes ``bench/out/dashboard.json``
(``dashboard_stalled.json``).
"""

from __future__ import annotations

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

from bench.common import machine_info  # noqa: E402
from fleet.config import load_config  # noqa: E402
from simulation.synthetic_fleet import SyntheticFleet  # noqa: E402

FLEETS = (2, 4)
WARMUP_S = 15.0
WINDOW_S = 40.0
TIME_SCALE = 10.0
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
_ROW = re.compile(rb'data-vehicle="([A-Za-z0-9_-]+)" data-covered="[0-9.]+" data-map-t="([0-9.]+)"')


def _messages(frame: bytes) -> bytes:
    """The msgpack part of one viser websocket frame (8-byte sizes, then zstd-compressed msgpack)."""
    import zstandard

    if len(frame) < 16:
        return b""
    inner = int.from_bytes(frame[0:8], "little")
    size = int.from_bytes(frame[8:16], "little")
    try:
        return zstandard.ZstdDecompressor().decompress(frame[16 : 16 + size], max_output_size=inner)
    except zstandard.ZstdError:
        return b""


def fleet_config(n: int, tmp: Path) -> Path:
    """The two-vehicle mission widened to ``n`` vehicles side by side, each on its own 200 m x 250 m."""
    src = (_ROOT / "configs" / "two_vehicles.toml").read_text()
    text = src  # the curve is built in: found from any folder
    for i in range(3, n + 1):
        e0 = 50 + 200 * (i - 1)
        text += (
            f'\n[vehicles.auv{i}]\nworkspace = "{e0},-60:{e0 + 200},-60:{e0 + 200},-310:{e0},-310"\n'
            f"start_east_m = {e0 + 20}.0\nstart_north_m = -30.0\nstart_heading_deg = 180.0\n"
            "speed_mps = 1.0\nmax_turn_rate_dps = 10.0\ndepth_m = 5.0\n"
        )
    path = tmp / f"fleet_{n}.toml"
    path.write_text(text)
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(n: int, tmp: Path, browser: Any) -> dict[str, Any]:
    cfg_path = fleet_config(n, tmp)
    cfg = load_config(cfg_path)
    with SyntheticFleet(cfg, time_scale=TIME_SCALE) as fleet:
        fleet.record_publish_times = True
        port = free_port()
        proc = subprocess.Popen(
            [sys.executable, "-m", "commands.cli", "dashboard", "--config", str(cfg_path), "--router", fleet.endpoint,
             "--port", str(port), *(["--credentials", str(fleet.credentials)] if fleet.credentials else [])],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True, cwd=_ROOT,
        )
        try:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            if not line.startswith("dashboard: "):
                raise RuntimeError(f"the dashboard did not start: {line!r}")
            frames: list[tuple[float, int, bytes]] = []
            lock = threading.Lock()

            def on_ws(ws: Any) -> None:
                def on_frame(payload: Any) -> None:
                    data = payload if isinstance(payload, bytes) else str(payload).encode()
                    with lock:
                        frames.append((time.time(), len(data), data))

                ws.on("framereceived", on_frame)

            ctx = browser.new_context(viewport={"width": 1600, "height": 900})
            page = ctx.new_page()
            page.on("websocket", on_ws)
            page.goto(line.split(" ", 1)[1].strip())
            page.wait_for_timeout(WARMUP_S * 1000)
            w0, c0 = time.time(), cpu_s(proc.pid)
            with lock:
                frames.clear()
            page.wait_for_timeout(WINDOW_S * 1000)
            w1, c1 = time.time(), cpu_s(proc.pid)
            with lock:
                got = list(frames)
            ctx.close()
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        published = {(v, round(t, 1)): wall for v, t, wall in fleet.publish_log}
        mission_s = fleet.mission_t_s
    seen: set[tuple[str, float]] = set()
    lat: list[float] = []
    for wall, _, data in got:
        for m in _ROW.finditer(_messages(data)):
            key = (m.group(1).decode(), round(float(m.group(2)), 1))
            if key in seen or key not in published:
                continue
            seen.add(key)
            lat.append(wall - published[key])
    total_bytes = sum(size for _, size, _ in got)
    lat_ms = np.array(lat) * 1000.0
    return {
        "vehicles": n,
        "maps_received": len(lat),
        "latency_p50_ms": float(np.percentile(lat_ms, 50)) if len(lat) else None,
        "latency_p95_ms": float(np.percentile(lat_ms, 95)) if len(lat) else None,
        "bytes_per_s": total_bytes / (w1 - w0),
        "frames_per_s": len(got) / (w1 - w0),
        "dashboard_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0),
        "window_s": w1 - w0,
        "mission_s_reached": mission_s,
    }


STALL_TIME_SCALE = 20.0
STALL_WINDOW_S = 75.0


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _dashboard_pid(parent: int) -> int | None:
    """The ``dashboard`` child process of ``fleet up``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if ppid == parent and b"dashboard" in args:
            return int(d.name)
    return None


def stall_measure(condition: str, tmp: Path, browser: Any) -> dict[str, Any]:
    """One ``fleet up`` run with browsers as ``condition`` says (``none``, ``reading``, ``stalled``)."""
    sys.path.insert(0, str(_ROOT / "tests" / "browser"))
    from dashboard_helpers import StalledClient, dashboard_url

    out = tmp / f"up_{condition}"
    cmd = [
        sys.executable, "-m", "commands.cli", "up", str(_ROOT / "configs" / "two_vehicles.toml"), "--out", str(out),
        "--time-scale", str(STALL_TIME_SCALE), "--timeout", str(STALL_WINDOW_S),
        "--set", f'runtime.router_listen="tls/127.0.0.1:{free_port()}"', "--set", f"runtime.dashboard_port={free_port()}",
    ]
    import queue as _queue

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=_ROOT, start_new_session=True)
    lines: _queue.Queue[str] = _queue.Queue()
    def pump() -> None:
        for line in proc.stdout or ():
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    url = dashboard_url(lines, proc, 90.0)
    if url is None:
        proc.kill()
        raise RuntimeError("fleet up printed no dashboard URL")
    dash = _dashboard_pid(proc.pid)
    stalled: list[Any] = []
    ctx = None
    rss: list[float] = []
    c0 = c1 = cpu_s(dash) if dash else 0.0
    w0 = w1 = time.time()
    if condition in ("reading", "stalled"):
        ctx = browser.new_context(viewport={"width": 1600, "height": 900})
        ctx.new_page().goto(url)
    if condition == "stalled":
        stalled = [StalledClient(url) for _ in range(3)]
        time.sleep(5.0)
        if ctx is not None:
            ctx.close()  # a browser that goes away mid-stream
        ctx = None
    while proc.poll() is None:
        if dash:
            try:
                rss.append(_rss_mb(dash))
                c1, w1 = cpu_s(dash), time.time()
            except OSError:
                pass
        time.sleep(1.0)
    unread = [c.unread_bytes() for c in stalled]
    for c in stalled:
        c.close()
    if ctx is not None:
        ctx.close()
    sim = json.loads((out / "sim.json").read_text())
    agents = {n: json.loads((out / f"agent_{n}.json").read_text()) for n in sim["vehicles"]}
    late = sum(v["stats"].get("late_guidance", 0) for v in sim["vehicles"].values())
    frames = sum(a["runtime"]["counts"].get("frames", 0) for a in agents.values())
    telem = {n: sum(v for k, v in a["runtime"]["counts"].items() if k.startswith("telemetry_") and k != "telemetry_failed")
             for n, a in agents.items()}
    return {
        "condition": condition,
        "wall_s": STALL_WINDOW_S,
        "keyframes": frames,
        "late_guidance": late,
        "late_fraction": late / frames if frames else None,
        "telemetry_per_s": {n: t / STALL_WINDOW_S for n, t in telem.items()},
        "dashboard_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0) if dash and w1 > w0 else None,
        "dashboard_rss_mb": [min(rss), max(rss)] if rss else None,
        "stalled_unread_bytes": unread,
    }


def _runs(measure_one: Any, cases: tuple[Any, ...]) -> list[dict[str, Any]]:
    """``measure_one(case, tmp, browser)`` for every case, with one chromium and one temporary folder."""
    from playwright.sync_api import sync_playwright

    exe = os.environ.get("FLEET_CHROMIUM", "/usr/bin/chromium")
    with tempfile.TemporaryDirectory() as d, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            return [measure_one(case, Path(d), browser) for case in cases]
        finally:
            browser.close()


def _write(name: str, time_scale: float, rows: list[dict[str, Any]]) -> None:
    out = _ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / name).write_text(
        json.dumps({"machine": machine_info(), "time_scale": time_scale, "results": rows}, indent=2) + "\n"
    )


def main_stalled() -> None:
    rows = _runs(stall_measure, ("none", "reading", "stalled"))
    print(f"{'browsers':>9} {'keyframes':>9} {'late':>6} {'late %':>7} {'telemetry/s per agent':>22} {'CPU %':>6} {'RSS MB':>12}")
    for r in rows:
        tel = " ".join(f"{v:.1f}" for v in r["telemetry_per_s"].values())
        rss = r["dashboard_rss_mb"]
        print(
            f"{r['condition']:>9} {r['keyframes']:>9} {r['late_guidance']:>6} {100 * (r['late_fraction'] or 0):>7.1f} "
            f"{tel:>22} {r['dashboard_cpu_pct'] or float('nan'):>6.1f} "
            f"{(f'{rss[0]:.0f}-{rss[1]:.0f}' if rss else '-'):>12}"
        )
    _write("dashboard_stalled.json", STALL_TIME_SCALE, rows)


def main() -> None:
    if "--stalled" in sys.argv[1:]:
        main_stalled()
        return
    rows = _runs(measure, FLEETS)
    print(f"{'N':>3} {'maps':>5} {'p50 ms':>8} {'p95 ms':>8} {'kB/s':>8} {'frames/s':>9} {'CPU %':>6}")
    for r in rows:
        print(
            f"{r['vehicles']:>3} {r['maps_received']:>5} {r['latency_p50_ms'] or float('nan'):>8.0f} "
            f"{r['latency_p95_ms'] or float('nan'):>8.0f} {r['bytes_per_s'] / 1e3:>8.1f} {r['frames_per_s']:>9.1f} "
            f"{r['dashboard_cpu_pct']:>6.1f}"
        )
    _write("dashboard.json", TIME_SCALE, rows)


if __name__ == "__main__":
    main()
