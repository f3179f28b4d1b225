"""Latency of the trajectory smoother per keyframe, at several window sizes.

For each window size W the script dead-reckons W keyframes, then runs a surfaced phase: every ``STEP``
keyframes a GPS fix on the newest keyframe and a global update with ``max_window_start = n - W``, which
holds the window at about W + STEP poses (the information criterion alone would shrink it, since fixes this
frequent add little information far back). It times

* an odometry-only keyframe: ``add_odometry`` plus ``belief`` of the new keyframe (what the agent does
  between global updates), and
* a global update: ``add_position_fix`` plus ``optimize`` (window solve, marginals of every window pose,
  information gains, marginalisation of the STEP oldest poses).

The window cap (``estimator.max_window_keyframes``) is raised above the largest window measured here.

A last row runs the two-vehicle mission in process with every acoustic packet lost (``loss_rows``): with no
contact the window is bounded only by GPS fixes and the cap; it records the slowest keyframe (a fleet step:
both vehicles' keyframes with their global updates) and the largest window.

Run from the repository root: ``python -m bench.bench_smoother`` (or ``python bench/bench_smoother.py``).
Prints tables and writes ``bench/out/smoother.json``.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import gtsam  # noqa: E402

from bench.common import machine_info  # noqa: E402
from fleet.config import EstimatorConfig  # noqa: E402
from simulation.runner import FleetRun  # noqa: E402
from vehicle_agent.beliefs import Odometry, PositionFix  # noqa: E402
from vehicle_agent.smoother import TrajectorySmoother  # noqa: E402

WINDOWS = (300, 1000, 3000)
STEP = 10
GLOBAL_UPDATES = {300: 60, 1000: 40, 3000: 25}
WARMUP_UPDATES = 3
Q_ODO = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
GPS_SIGMA_M = 1.7
OUT = _ROOT / "bench" / "out" / "smoother.json"


def _run(window: int, rng: np.random.Generator) -> dict[str, Any]:
    cfg = EstimatorConfig(max_window_keyframes=window + 4 * STEP)
    sm = TrajectorySmoother(cfg, t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=0.0)
    chol = np.linalg.cholesky(Q_ODO)
    truth = gtsam.Pose2()
    turn = 0.0
    odo_ns: list[int] = []
    global_ns: list[int] = []
    solved_sizes: list[int] = []

    def step() -> None:
        nonlocal truth, turn
        turn = 0.98 * turn + 0.01 * rng.normal()
        truth = truth.compose(gtsam.Pose2(1.0, 0.0, turn))
        e = chol @ rng.normal(size=3)
        odo = Odometry(
            t_s=float(sm.num_keyframes), dx_m=1.0 + e[0], dy_m=e[1], dtheta_rad=turn + e[2], cov=Q_ODO
        )
        t0 = time.perf_counter_ns()
        k = sm.add_odometry(odo)
        sm.belief(k)
        odo_ns.append(time.perf_counter_ns() - t0)

    for _ in range(window):
        step()
    for u in range(GLOBAL_UPDATES[window] + WARMUP_UPDATES):
        for _ in range(STEP):
            step()
        k = sm.num_keyframes - 1
        fix = PositionFix(
            t_s=float(k),
            east_m=truth.x() + GPS_SIGMA_M * rng.normal(),
            north_m=truth.y() + GPS_SIGMA_M * rng.normal(),
            sigma_m=GPS_SIGMA_M,
        )
        size = sm.window_size
        t0 = time.perf_counter_ns()
        sm.add_position_fix(k, fix)
        sm.optimize(max_window_start=sm.num_keyframes - window)
        dt = time.perf_counter_ns() - t0
        if u >= WARMUP_UPDATES:
            global_ns.append(dt)
            solved_sizes.append(size)
    odo_us = np.array(odo_ns) / 1e3
    glob_ms = np.array(global_ns) / 1e6
    return {
        "window_poses": window,
        "window_at_solve_mean": float(np.mean(solved_sizes)),
        "odometry_samples": int(odo_us.size),
        "odometry_median_us": float(np.median(odo_us)),
        "odometry_p99_us": float(np.percentile(odo_us, 99)),
        "global_samples": int(glob_ms.size),
        "global_median_ms": float(np.median(glob_ms)),
        "global_p99_ms": float(np.percentile(glob_ms, 99)),
    }


def loss_rows(loss: float = 1.0, seed: int = 3) -> dict[str, Any]:
    """The two-vehicle mission in process with ``loss`` of the packets lost: slowest keyframe, largest window."""
    from bench.before_after import loss_mission

    return loss_mission(FleetRun, _ROOT, loss, seed)


def main() -> None:
    rng = np.random.default_rng(1)
    rows = [_run(w, rng) for w in WINDOWS]
    header = (
        f"{'window':>7} {'at solve':>9} | {'odo med us':>10} {'odo p99 us':>10} | "
        f"{'glob med ms':>11} {'glob p99 ms':>11} {'n':>4}"
    )
    print("TrajectorySmoother latency per keyframe")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['window_poses']:>7} {r['window_at_solve_mean']:>9.0f} | {r['odometry_median_us']:>10.1f} "
            f"{r['odometry_p99_us']:>10.1f} | {r['global_median_ms']:>11.1f} {r['global_p99_ms']:>11.1f} "
            f"{r['global_samples']:>4}"
        )
    loss = loss_rows()
    print("\ntwo vehicles, every packet lost, in process (a fleet step = one keyframe of each vehicle)")
    print(f"{'keyframes':>9} {'max window':>10} {'cap':>5} | {'step med ms':>11} {'p99 ms':>8} {'max ms':>8}")
    print(f"{loss['keyframes']:>9} {loss['max_window_keyframes']:>10} {loss['window_cap']:>5} | "
          f"{loss['step_median_ms']:>11.2f} {loss['step_p99_ms']:>8.2f} {loss['step_max_ms']:>8.1f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "benchmark": "smoother",
        "machine_info": machine_info(),
        "numpy": np.__version__,
        "gtsam": importlib.metadata.version("gtsam"),
        "step_keyframes_between_fixes": STEP,
        "rows": rows,
        "total_loss": loss,
    }
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(_ROOT)}")


if __name__ == "__main__":
    main()
