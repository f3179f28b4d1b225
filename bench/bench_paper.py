"""Paper mode in process, before and after: per-sample crediting and the four cases of Table 1.

``python -m bench.bench_paper [--baseline REV] [--seed S]`` measures, against the current code and against
the code of ``REV`` (a detached ``git worktree`` under ``bench/out/``, as ``bench.before_after`` makes it;
default :data:`DEFAULT_BASELINE`, the code before per-sample crediting was compiled), one tree after the
other in a fresh interpreter each, so that both columns share the machine's load:

* per-sample crediting (the trial's reading every 0.5 m along the track, ``pass_credit = "per-sample"``):
  cell-updates per second recording a straight 3 km pass one segment a call, 100 levels, sigma 1 to 4 m;
* one mission of each of Table 1's four cases in ``configs/paper_table1.toml`` (seed ``S``), whole, in
  process: wall seconds and simulated seconds per wall second, and the mean path per vehicle, which must be
  the same in both trees (the change is one of speed only).

Only the packages' public API is used, so the old tree's own code runs. Prints a table and writes
``bench/out/paper.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
OUT = _ROOT / "bench" / "out" / "paper.json"
DEFAULT_BASELINE = "1db3b70"
CASES = {
    "zero-error": ('mission.planner="zero-error"', "channel.comms=false"),
    "adaptive + cooperative": ('mission.planner="adaptive"', "channel.comms=true"),
    "adaptive, no communication": ('mission.planner="adaptive"', "channel.comms=false"),
    "worst-case": ('mission.planner="worst-case"', "channel.comms=true"),
}
_MARK = "@@bench_paper@@ "


def per_sample_throughput(levels: int = 100, length_m: float = 3000.0) -> dict[str, float]:
    """Cell-updates per second of per-sample crediting over a straight pass, one segment a call."""
    import numpy as np

    from fleet.config import CoverageConfig
    from vehicle_agent.beliefs import PoseBelief
    from vehicle_agent.coverage_map import CoverageMap
    from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
    from vehicle_agent.sensor_curve import SensorCurve, find_curve
    from vehicle_agent.workspace import Workspace

    model = SingleReadingModel(SensorCurve.from_csv(find_curve("field_lateral_range.csv")), ConfidenceLevels(levels, 0.95))
    ws = Workspace.from_polygon(((0.0, 0.0), (400.0, 0.0), (400.0, 3200.0), (0.0, 3200.0)), 1.0)
    cfg = CoverageConfig(levels=levels, pass_credit="per-sample")
    n = int(length_m)
    beliefs = [PoseBelief(0.0, 200.0, 100.0 + i, math.pi / 2, np.eye(2) * (1.0 + 3.0 * i / n) ** 2) for i in range(n + 1)]
    warm = CoverageMap(model, ws, cfg)  # builds the tables and loads the kernels
    for b0, b1 in itertools.pairwise(beliefs):
        warm.record_segment(b0, b1)
    cmap = CoverageMap(model, ws, cfg)
    t = time.perf_counter()
    for b0, b1 in itertools.pairwise(beliefs):
        cmap.record_segment(b0, b1)
    dt = time.perf_counter() - t
    return {"levels": levels, "cell_updates": cmap.updates, "seconds": dt, "cell_updates_per_s": cmap.updates / dt}


def paper_missions(tree: Path, seed: int) -> list[dict[str, Any]]:
    """Each of Table 1's four cases, one mission of seed ``seed``, in process."""
    from fleet.config import load_config
    from simulation.runner import run_mission

    rows = []
    for label, overrides in CASES.items():
        cfg = load_config(tree / "configs" / "paper_table1.toml", [*overrides, f"mission.seed={seed}"])
        t = time.perf_counter()
        r = run_mission(cfg)
        wall = time.perf_counter() - t
        vehicles = list(r["vehicles"].values())
        sim_s = max(v["duration_s"] for v in vehicles)
        rows.append({
            "case": label, "seed": seed, "wall_s": wall, "sim_s": sim_s, "sim_s_per_wall_s": sim_s / wall,
            "mean_path_m": sum(v["path_length_m"] for v in vehicles) / len(vehicles),
        })
    return rows


def probe(tree: Path, seed: int) -> dict[str, Any]:
    return {"per_sample": per_sample_throughput(), "missions": paper_missions(tree, seed)}


def measure(tree: Path, seed: int) -> dict[str, Any]:
    """:func:`probe` against ``tree`` in a fresh interpreter with the tree first on ``PYTHONPATH``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--tree", str(tree), "--seed", str(seed)],
                         cwd=tree, env=env, stdout=subprocess.PIPE, text=True, check=True).stdout
    figures = next(json.loads(line[len(_MARK):]) for line in out.splitlines() if line.startswith(_MARK))
    return {"figures": figures, "wall_s": time.perf_counter() - t0, "loadavg_1min_before": load0,
            "loadavg_1min_after": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision of the old code (default %(default)s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--tree", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.tree:  # the probe, inside the tree measured
        sys.path.insert(0, str(args.tree.resolve()))
        print(_MARK + json.dumps(probe(args.tree.resolve(), args.seed)), flush=True)
        return
    sys.path.insert(0, str(_ROOT))
    from bench.before_after import _git, baseline_tree
    from bench.common import machine_info

    old = baseline_tree(args.baseline)
    before, after = measure(old, args.seed), measure(_ROOT, args.seed)
    b, a = before["figures"], after["figures"]
    print(f"\npaper mode in process, before ({args.baseline}) and after, one run on this machine")
    print(f"{'':34} {'before':>12} {'after':>12} {'ratio':>7}")
    bs, as_ = b["per_sample"]["cell_updates_per_s"], a["per_sample"]["cell_updates_per_s"]
    print(f"{'per-sample crediting, M cell-upd/s':34} {bs / 1e6:>12.3f} {as_ / 1e6:>12.3f} {as_ / bs:>6.1f}x")
    for mb, ma in zip(b["missions"], a["missions"], strict=True):
        print(f"{mb['case'] + ', wall s':34} {mb['wall_s']:>12.1f} {ma['wall_s']:>12.1f} {mb['wall_s'] / ma['wall_s']:>6.1f}x"
              f"   path {mb['mean_path_m']:.1f} / {ma['mean_path_m']:.1f} m")
    total_b = sum(m["wall_s"] for m in b["missions"])
    total_a = sum(m["wall_s"] for m in a["missions"])
    print(f"{'the four missions, wall s':34} {total_b:>12.1f} {total_a:>12.1f} {total_b / total_a:>6.1f}x")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"machine": machine_info(), "baseline": {"rev": args.baseline,
                                                                      "commit": _git("rev-parse", args.baseline)},
                               "after": {"commit": _git("rev-parse", "HEAD")}, "before": before, "after_figures": after},
                              indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
