"""Planning time per leg of the adaptive planner, in teams of 2 and 8 vehicles (strict and paper criterion).

Each vehicle surveys its own 200 m x 250 m workspace side by side (``configs/two_vehicles.toml`` widened to
N, as in ``bench.bench_fleet``), with cooperative estimation, for ``DURATION_S`` simulated seconds. Every call
the guidance makes into each vehicle's planner is timed: ``next_leg`` (plan the next leg at the end of the
current one), ``revise`` (replan it before it starts, every 5 s in transit) and ``update`` (the real-time
feedback on the leg, every 5 s). The planning time per leg is the sum of all of them over the legs flown.
The planner's work does not depend on N (each vehicle plans over its own map); what N changes is the
estimator work between calls, which this does not time.

Run from the repository root: ``python -m bench.bench_planner``. Prints a table and writes
``bench/out/planner.json``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.bench_fleet import team_config  # noqa: E402
from bench.common import machine_info  # noqa: E402
from simulation.runner import FleetRun  # noqa: E402

TEAMS = (2, 8)
DURATION_S = 2400.0
OUT = _ROOT / "bench" / "out" / "planner.json"


def run(n: int, criterion: str) -> dict[str, Any]:
    cfg = team_config(n, comms=True, duration_s=DURATION_S)
    if criterion == "paper":
        cov = dataclasses.replace(cfg.coverage, criterion="paper", pass_credit="per-sample")
        cfg = cfg.replace(coverage=cov, planner=dataclasses.replace(cfg.planner, eta_m=0.0))
    fleet = FleetRun(cfg)
    spent: dict[str, list[float]] = defaultdict(list)
    for r in fleet.runs:
        planner = r.core.planner
        for name in ("next_leg", "revise", "update"):
            inner = getattr(planner, name)

            def timed(*a: Any, _f: Any = inner, _n: str = name, **k: Any) -> Any:
                t0 = time.perf_counter()
                out = _f(*a, **k)
                spent[_n].append(time.perf_counter() - t0)
                return out

            setattr(planner, name, timed)
    t0 = time.perf_counter()
    while not fleet.done:
        fleet.step()
    wall = time.perf_counter() - t0
    legs = sum(len([leg for leg in r.core.planner.planned_tracks() if not leg.projected]) for r in fleet.runs)
    total = sum(sum(v) for v in spent.values())
    return {
        "vehicles": n,
        "criterion": criterion,
        "simulated_s": DURATION_S,
        "wall_s": wall,
        "legs": legs,
        "planning_s_per_leg": total / max(legs, 1),
        "planning_share": total / wall,
        **{f"{k}_ms": 1000.0 * sum(v) / len(v) for k, v in spent.items() if v},
        **{f"{k}_calls": len(v) for k, v in spent.items()},
    }


def main() -> None:
    rows = [run(n, c) for c in ("strict", "paper") for n in TEAMS]
    print("| criterion | vehicles | legs (all vehicles) | planning per leg (s) | next_leg (ms) | revise (ms) | update (ms) | share of the run's wall time |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['criterion']} | {r['vehicles']} | {r['legs']} | {r['planning_s_per_leg']:.2f} | {r.get('next_leg_ms', 0):.0f} "
            f"| {r.get('revise_ms', 0):.0f} | {r.get('update_ms', 0):.0f} | {100 * r['planning_share']:.0f} % |"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"machine": machine_info(), "duration_s": DURATION_S, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
