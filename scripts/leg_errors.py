"""Cross-track error per pass: absolute, as the estimate's own sigma has it, and relative to the pass before.

    python scripts/leg_errors.py configs/two_vehicles.toml --seeds 1-5 [--set KEY=VALUE ...] [--json OUT]

Runs each seed in process (``simulation.runner``) and, for every vehicle and every pass (a run of keyframes
the sonar recorded over on one leg), over its keyframes: the cross-track error of the estimate the map was first
credited with at that keyframe against the truth (mean and rms), the estimate's own cross-track sigma there
(mean), and the rms difference between this pass's error and the previous pass's at the same along-track
positions (1 m bins). Passes shorter than 20 keyframes are left out.

Why: the planners and the coverage map take each pass's cross-track error as independent of its
neighbour's, with the pass's absolute sigma. Whether a cell between two adjacent passes is seen depends
on where the two passes really lie relative to each other, so this prints how far apart the two sigmas
are in practice: the absolute one the plan is made with, and the relative one the gap actually depends on.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fleet.config import load_config
from simulation.runner import FleetRun

__all__ = ["leg_errors", "main"]


def leg_errors(config: Path, seed: int, sets: list[str]) -> dict[str, list[dict[str, float]]]:
    """Per vehicle, per pass: index, keyframes, error mean/rms, sigma, relative rms (to the pass before)."""
    cfg = load_config(config, [*sets, f"mission.seed={seed}"])
    fleet = FleetRun(cfg)
    # per vehicle: passes, each a list of (along-track u, cross-track error, cross-track sigma)
    samples: dict[str, list[list[tuple[float, float, float]]]] = {r.name: [] for r in fleet.runs}
    was_on: dict[str, int | None] = {r.name: None for r in fleet.runs}  # the leg being recorded on, if any
    while not fleet.done:
        fleet.step()
        for r in fleet.runs:
            out = r.core.last_output
            if r.done or out is None or not out.recording:
                was_on[r.name] = None
                continue
            if was_on[r.name] != out.leg_index:
                samples[r.name].append([])
            was_on[r.name] = out.leg_index
            b, t = r.core.belief(), r.sim.truth
            f = r.planner.frame
            u_est, v_est = f.to_uv(b.east_m, b.north_m)
            _, v_true = f.to_uv(t.east_m, t.north_m)
            nr = np.asarray(f.normal)
            sigma = math.sqrt(float(nr @ b.cov_en_m2 @ nr))
            samples[r.name][-1].append((float(u_est), float(v_est - v_true), sigma))
    out_legs: dict[str, list[dict[str, float]]] = {}
    for name, passes in samples.items():
        rows: list[dict[str, float]] = []
        prev: dict[int, float] | None = None
        for index, one in enumerate(p for p in passes if len(p) >= 20):
            a = np.asarray(one)
            by_u = {round(u): e for u, e, _ in a}
            rel = math.nan
            if prev is not None:
                d = [e - prev[u] for u, e in by_u.items() if u in prev]
                if d:
                    rel = float(np.sqrt(np.mean(np.square(d))))
            rows.append({"pass": index, "keyframes": len(a), "error_mean_m": float(a[:, 1].mean()),
                         "error_rms_m": float(np.sqrt(np.mean(a[:, 1] ** 2))), "sigma_mean_m": float(a[:, 2].mean()),
                         "relative_rms_m": rel})
            prev = by_u
        out_legs[name] = rows
    return out_legs


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-", 1)
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", type=Path)
    ap.add_argument("--seeds", default="1-3", help="a range (1-5) or a list (1,4,7)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", type=Path, help="write every pass's figures here")
    args = ap.parse_args(argv)
    runs: dict[str, Any] = {}
    sig: list[float] = []
    err: list[float] = []
    rel: list[float] = []
    print("| seed | vehicle | pass | keyframes | error mean (m) | error rms (m) | sigma mean (m) | relative rms (m) |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in _seeds(args.seeds):
        legs = runs[str(seed)] = leg_errors(args.config, seed, args.sets)
        for name, rows in legs.items():
            for r in rows:
                print(f"| {seed} | {name} | {r['pass']} | {r['keyframes']} | {r['error_mean_m']:.2f} | "
                      f"{r['error_rms_m']:.2f} | {r['sigma_mean_m']:.2f} | {r['relative_rms_m']:.2f} |")
                sig.append(r["sigma_mean_m"])
                err.append(r["error_rms_m"])
                if math.isfinite(r["relative_rms_m"]):
                    rel.append(r["relative_rms_m"])
    summary = {"passes": len(sig), "sigma_mean_m": float(np.mean(sig)), "error_rms_m": float(np.sqrt(np.mean(np.square(err)))),
               "relative_rms_m": float(np.sqrt(np.mean(np.square(rel))))}
    print(f"\nover {summary['passes']} passes: the estimate's cross-track sigma {summary['sigma_mean_m']:.2f} m (mean), "
          f"its error {summary['error_rms_m']:.2f} m rms, the error relative to the pass before "
          f"{summary['relative_rms_m']:.2f} m rms")
    if args.json is not None:
        args.json.write_text(json.dumps({"config": str(args.config), "sets": args.sets, "summary": summary,
                                         "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
