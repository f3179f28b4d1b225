"""Encode and decode time of the cooperative acoustic packet, per packet, for N = 2, 4 and 8 vehicles.

Two packet kinds per N: the worst case (every teammate with a contact point and a range, a GPS fix: the
largest packet) and a typical one (ranges from half the teammates, no fix). Each is encoded and decoded
``REPEATS`` times in a loop; the table gives the median over ``ROUNDS`` rounds of the mean per packet.

Run from the repository root: ``python -m bench.bench_codec`` (or ``python bench/bench_codec.py``).
Prints a table and writes ``bench/out/codec.json``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.common import machine_info  # noqa: E402
from fleet.wire.packet import (  # noqa: E402
    CoopPacket,
    FixReport,
    PoseChange,
    RangeReport,
    TeammateReport,
    decode,
    encode,
    max_packet_bytes,
)

TEAMS = (2, 4, 8)
REPEATS = 300
ROUNDS = 7
OUT = _ROOT / "bench" / "out" / "codec.json"


def _pose_change(rng: np.random.Generator) -> PoseChange:
    a = rng.normal(size=(3, 3)) * np.array([0.5, 0.5, 0.01])
    return PoseChange(
        float(rng.uniform(-300, 300)),
        float(rng.uniform(-300, 300)),
        float(rng.uniform(-3, 3)),
        a @ a.T + 1e-6 * np.eye(3),
    )


def _packet(n: int, *, worst: bool, rng: np.random.Generator) -> CoopPacket:
    slot = 5000
    mates = []
    for v in range(1, n):
        has_range = worst or v % 2 == 1
        rr = RangeReport(slot - n + v, float(rng.uniform(50, 3000)), _pose_change(rng)) if has_range else None
        mates.append(TeammateReport(v, True, slot - n, _pose_change(rng), rr))
    fix = FixReport(4990.0, 120.3, -45.8, 1.7, _pose_change(rng)) if worst else None
    return CoopPacket(0, slot, 30.0, tuple(mates), fix)


def _time_us(fn: Any, arg: Any) -> float:
    rounds = []
    for _ in range(ROUNDS):
        t0 = time.perf_counter_ns()
        for _ in range(REPEATS):
            fn(arg)
        rounds.append((time.perf_counter_ns() - t0) / REPEATS / 1e3)
    return float(np.median(rounds))


def main() -> None:
    rng = np.random.default_rng(3)
    rows = []
    for n in TEAMS:
        for kind in ("worst", "typical"):
            p = _packet(n, worst=kind == "worst", rng=rng)
            wire = encode(p, n)
            rows.append(
                {
                    "n_vehicles": n,
                    "packet": kind,
                    "bytes": len(wire),
                    "max_bytes": max_packet_bytes(n),
                    "encode_us": _time_us(lambda q, n=n: encode(q, n), p),
                    "decode_us": _time_us(lambda b, n=n: decode(b, n), wire),
                }
            )
    header = f"{'N':>3} {'packet':>8} {'bytes':>6} {'max B':>6} | {'encode us':>10} {'decode us':>10}"
    print("Cooperative packet codec, time per packet")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['n_vehicles']:>3} {r['packet']:>8} {r['bytes']:>6} {r['max_bytes']:>6} | "
            f"{r['encode_us']:>10.1f} {r['decode_us']:>10.1f}"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "benchmark": "codec",
        "machine_info": machine_info(),
        "numpy": np.__version__,
        "repeats": REPEATS,
        "rounds": ROUNDS,
        "rows": rows,
    }
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(_ROOT)}")


if __name__ == "__main__":
    main()
