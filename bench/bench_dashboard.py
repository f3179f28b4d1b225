"""End-to-end cost of the dashboard: agent publish -> browser receive latency, bytes/s to a browser, CPU.

For 2 and 4 vehicles: a synthetic fleet (``shoreside.synthetic_fleet``: the real channel emulator on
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

Run from the repository root: ``python -m bench.bench_dashboard`` (needs chromium at ``$FLEET_CHROMIUM``
or ``/usr/bin/chromium``). Prints a table and writes ``bench/out/dashboard.json``.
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
from shoreside.synthetic_fleet import SyntheticFleet  # noqa: E402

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
    curve = (_ROOT / "configs" / "curves" / "field_lateral_range.csv").resolve()
    text = src.replace('csv_path = "curves/field_lateral_range.csv"', f'csv_path = "{curve}"')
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
            [sys.executable, "-m", "fleet.cli", "dashboard", "--config", str(cfg_path), "--router", fleet.endpoint,
             "--port", str(port)],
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


def main() -> None:
    from playwright.sync_api import sync_playwright

    exe = os.environ.get("FLEET_CHROMIUM", "/usr/bin/chromium")
    rows = []
    with tempfile.TemporaryDirectory() as d, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            for n in FLEETS:
                rows.append(measure(n, Path(d), browser))
        finally:
            browser.close()
    print(f"{'N':>3} {'maps':>5} {'p50 ms':>8} {'p95 ms':>8} {'kB/s':>8} {'frames/s':>9} {'CPU %':>6}")
    for r in rows:
        print(
            f"{r['vehicles']:>3} {r['maps_received']:>5} {r['latency_p50_ms'] or float('nan'):>8.0f} "
            f"{r['latency_p95_ms'] or float('nan'):>8.0f} {r['bytes_per_s'] / 1e3:>8.1f} {r['frames_per_s']:>9.1f} "
            f"{r['dashboard_cpu_pct']:>6.1f}"
        )
    out = _ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "dashboard.json").write_text(
        json.dumps({"machine": machine_info(), "time_scale": TIME_SCALE, "results": rows}, indent=2) + "\n"
    )


if __name__ == "__main__":
    main()
