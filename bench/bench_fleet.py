"""Speed of the in-process fleet runner: simulated seconds per wall second for teams of 2, 4 and 8.

Each vehicle surveys its own 200 m x 250 m workspace side by side (configs/two_vehicles.toml widened to N),
with cooperative estimation over the channel model (field loss taxonomy at 20 %), for ``DURATION_S``
simulated seconds; and the same team with communication off. Every received packet triggers a global
update (window re-solve and coverage recompute) at its receiver, which is where a team's cost goes.

Run from the repository root: ``python -m bench.bench_fleet``. Prints a table and writes
``bench/out/fleet.json``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.common import machine_info  # noqa: E402
from fleet.config import Config, _build  # noqa: E402
from simulation.runner import FleetRun  # noqa: E402

TEAMS = (2, 4, 8)
DURATION_S = 900.0
OUT = _ROOT / "bench" / "out" / "fleet.json"


def team_config(n: int, *, comms: bool, duration_s: float = DURATION_S) -> Config:
    """``configs/two_vehicles.toml`` with ``n`` vehicles side by side (15 s slots beyond two, rate 3 beyond four)."""
    data = tomllib.loads((_ROOT / "configs" / "two_vehicles.toml").read_text())
    data["vehicles"] = {
        f"v{i}": {
            "workspace": f"{50 + 200 * i},-60:{250 + 200 * i},-60:{250 + 200 * i},-310:{50 + 200 * i},-310",
            "start_east_m": 70.0 + 200 * i,
            "start_north_m": -30.0,
        }
        for i in range(n)
    }
    data["channel"].update({"comms": comms, "tdma_slot_s": 10.0 if n <= 2 else 15.0, "rate": 1 if n <= 4 else 3})
    data["mission"]["max_duration_s"] = duration_s
    cfg: Config = _build(Config, data, "")
    return dataclasses.replace(cfg, base_dir=str(_ROOT / "configs"))


def run(n: int, comms: bool) -> dict[str, Any]:
    fleet = FleetRun(team_config(n, comms=comms))
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    while not fleet.done:
        fleet.step()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    sim_s = max(r.t_s for r in fleet.runs)
    used = sum(r.core.coop.stats["packets_used"] for r in fleet.runs if r.core.coop is not None)
    updates = sum(len(r.core.estimator.updates) for r in fleet.runs)
    windows = [u.keyframes for r in fleet.runs for u in r.core.estimator.updates]
    return {
        "vehicles": n,
        "comms": comms,
        "sim_s": sim_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "sim_s_per_wall_s": sim_s / wall,
        "packets_used": used,
        "global_updates": updates,
        "mean_window_keyframes": sum(windows) / len(windows) if windows else 0.0,
        "ms_per_vehicle_keyframe": 1000.0 * wall / (sim_s * n),
    }


def main() -> None:
    rows = [run(n, comms) for n in TEAMS for comms in (True, False)]
    print(f"{'N':>3} {'comms':>6} {'sim s':>7} {'wall s':>7} {'sim/wall':>9} {'ms/veh-kf':>10} {'pkts used':>10} {'updates':>8} {'window':>7}")
    for r in rows:
        print(
            f"{r['vehicles']:>3} {('on' if r['comms'] else 'off'):>6} {r['sim_s']:>7.0f} {r['wall_s']:>7.1f} "
            f"{r['sim_s_per_wall_s']:>9.1f} {r['ms_per_vehicle_keyframe']:>10.2f} {r['packets_used']:>10} "
            f"{r['global_updates']:>8} {r['mean_window_keyframes']:>7.0f}"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"machine": machine_info(), "duration_s": DURATION_S, "rows": rows}, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
