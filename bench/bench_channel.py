"""Throughput of the acoustic channel model: packets per second for 2, 4 and 8 vehicles.

Two traffic patterns, both with the field loss taxonomy and 3 m ranging noise:

* ``tdma``: every vehicle sends one packet in its own 10 s slot (the fleet's real pattern), sized like
  the cooperative packet (~24 B per teammate), at the smallest rate that carries it; ``due`` is called
  once per slot.
* ``contention``: no TDMA; every vehicle sends whenever its previous packet has left the water plus an
  exponential wait (mean 4 N s, so the channel load stays about constant with N), so arrivals overlap
  and collisions and half-duplex losses are resolved often; ``due`` is called every 0.5 s of simulated
  time.

Vehicles hold stations on a 1.5 km circle, each circling it at 1 m/s (radius 200 m), at 5–40 m depth. Time is simulated, so the figures
are CPU cost: transmissions/s, per-receiver copies/s, and microseconds per copy (transmit + due).

Run from the repository root: ``python -m bench.bench_channel`` (or ``python bench/bench_channel.py``).
Prints a table and writes ``bench/out/channel.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.common import machine_info  # noqa: E402
from channel_emulator.channel_model import ChannelModel, ChannelParams  # noqa: E402
from fleet.modem import MODEM_RATES  # noqa: E402

FLEETS = (2, 4, 8)
TRANSMISSIONS = 20000
OUT = _ROOT / "bench" / "out" / "channel.json"


def _packet(n: int) -> tuple[bytes, int]:
    size = 16 + 24 * (n - 1)
    rate = next(r for r in (0, 1, 3, 5) if MODEM_RATES[r].max_bytes >= size)
    return bytes(size), rate


def _positions(names: list[str], t_s: float) -> dict[str, tuple[float, float, float]]:
    out = {}
    w = 1.0 / 200.0  # 1 m/s around a 200 m circle about each vehicle's station
    for i, name in enumerate(names):
        a = 2 * math.pi * i / len(names)
        east = 1500.0 * math.cos(a) + 200.0 * math.cos(w * t_s + a)
        north = 1500.0 * math.sin(a) + 200.0 * math.sin(w * t_s + a)
        out[name] = (east, north, 5.0 + 35.0 * i / max(1, len(names) - 1))
    return out


def _run(n: int, mode: str) -> dict[str, Any]:
    names = [f"v{i + 1}" for i in range(n)]
    slot_s = 10.0
    params = ChannelParams(tdma_order=tuple(names) if mode == "tdma" else (), tdma_slot_s=slot_s, guard_s=2.0)
    model = ChannelModel(params, np.random.default_rng(11))
    payload, rate = _packet(n)
    rng = np.random.default_rng(12)
    fates: Counter[str] = Counter()
    # Positions on a 1 s grid, built before the clock starts: the bench times the model only.
    grid = [_positions(names, float(s)) for s in range(int(TRANSMISSIONS * slot_s) + 1)]
    gap_s = 4.0 * n
    t0 = time.perf_counter()
    if mode == "tdma":
        for k in range(TRANSMISSIONS):
            t_s = k * slot_s
            for e in model.due(t_s):
                fates[e.reason or e.fate] += 1
            model.transmit(names[k % n], t_s, payload, grid[int(t_s)], rate=rate)
    else:
        air_s = model.airtime_s(rate, len(payload))
        next_s = {name: float(rng.exponential(gap_s)) for name in names}
        t_s, sent, tick_s = 0.0, 0, 0.0
        while sent < TRANSMISSIONS:
            who = min(next_s, key=next_s.__getitem__)
            t_s = next_s[who]
            while tick_s + 0.5 <= t_s:
                tick_s += 0.5
                for e in model.due(tick_s):
                    fates[e.reason or e.fate] += 1
            model.transmit(who, t_s, payload, grid[min(int(t_s), len(grid) - 1)], rate=rate)
            next_s[who] = t_s + air_s + float(rng.exponential(gap_s))
            sent += 1
    for e in model.due(math.inf):
        fates[e.reason or e.fate] += 1
    dt = time.perf_counter() - t0
    c = model.counters
    assert c.sent == c.accounted and c.pending == 0
    return {
        "vehicles": n,
        "mode": mode,
        "packet_bytes": len(payload),
        "rate": rate,
        "transmissions": c.transmitted,
        "refused": dict(c.refused),
        "copies": c.sent,
        "seconds": dt,
        "transmissions_per_s": c.transmitted / dt,
        "copies_per_s": c.sent / dt,
        "us_per_copy": 1e6 * dt / max(1, c.sent),
        "delivered_fraction": c.delivered / max(1, c.sent),
        "fates": dict(sorted(fates.items())),
    }


def main() -> None:
    rows = [_run(n, mode) for mode in ("tdma", "contention") for n in FLEETS]
    header = (
        f"{'N':>2} {'mode':<10} {'bytes':>5} {'rate':>4} {'tx':>6} {'copies':>7} {'tx/s':>8} "
        f"{'copies/s':>9} {'us/copy':>7} {'deliv':>6} {'collision':>9} {'half_dup':>8}"
    )
    print("ChannelModel throughput (simulated time; field loss, 3 m ranging noise)")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['vehicles']:>2} {r['mode']:<10} {r['packet_bytes']:>5} {r['rate']:>4} {r['transmissions']:>6} "
            f"{r['copies']:>7} {r['transmissions_per_s']:>8.0f} {r['copies_per_s']:>9.0f} "
            f"{r['us_per_copy']:>7.1f} {r['delivered_fraction']:>6.1%} "
            f"{r['fates'].get('collision', 0):>9} {r['fates'].get('half_duplex', 0):>8}"
        )
    report = {
        "benchmark": "channel",
        "machine_info": machine_info(),
        "numpy": np.__version__,
        "transmissions_per_run": TRANSMISSIONS,
        "rows": rows,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(_ROOT)}")


if __name__ == "__main__":
    main()
