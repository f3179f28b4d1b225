"""Coverage engine benchmarks: update throughput, recompute cost after a global update, map memory.

Run: ``python -m bench.bench_coverage`` (from the repository root). Prints tables and writes
``bench/out/coverage.json``.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


from bench.common import machine_info  # noqa: E402
from fleet.config import CoverageConfig, EstimatorConfig  # noqa: E402
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix  # noqa: E402
from vehicle_agent.coverage_estimator import CoverageEstimator  # noqa: E402
from vehicle_agent.coverage_map import CoverageMap  # noqa: E402
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel  # noqa: E402
from vehicle_agent.sensor_curve import SensorCurve, find_curve  # noqa: E402
from vehicle_agent.smoother import TrajectorySmoother  # noqa: E402
from vehicle_agent.workspace import Workspace  # noqa: E402

CURVE = SensorCurve.from_csv(find_curve("field_lateral_range.csv"))


def _model(levels: int) -> SingleReadingModel:
    return SingleReadingModel(CURVE, ConfidenceLevels(levels, 0.95))


def throughput(levels: int, *, length_m: float = 3000.0, repeats: int = 3) -> dict[str, float]:
    """Cell-updates per second recording a straight pass, per-pass crediting, sigma growing 1..4 m.

    ``cell_updates_per_s``: the pass as one run (a window replay, a pass, a completion leg), best of
    ``repeats``; ``per_segment_cell_updates_per_s``: one segment per call, as each new keyframe is recorded.
    """
    model = _model(levels)
    ws = Workspace.from_polygon(((0.0, 0.0), (400.0, 0.0), (400.0, 3200.0), (0.0, 3200.0)), 1.0)
    cmap = CoverageMap(model, ws, CoverageConfig(levels=levels))
    n = int(length_m)
    beliefs = [PoseBelief(0.0, 200.0, 100.0 + i, math.pi / 2, np.eye(2) * (1.0 + 3.0 * i / n) ** 2) for i in range(n + 1)]
    for b0, b1 in itertools.pairwise(beliefs):  # warm the tables
        cmap.record_segment(b0, b1)
    best = math.inf
    for _ in range(repeats):
        cmap.updates = 0
        t = time.perf_counter()
        cmap.record_segments(beliefs)
        best = min(best, time.perf_counter() - t)
    cmap.updates = 0
    t = time.perf_counter()
    for b0, b1 in itertools.pairwise(beliefs):
        cmap.record_segment(b0, b1)
    dt = time.perf_counter() - t
    per_segment = cmap.updates / dt
    run = cmap.updates / best
    return {"levels": levels, "cell_updates": cmap.updates, "seconds": cmap.updates / run,
            "cell_updates_per_s": run, "per_segment_cell_updates_per_s": per_segment}


def _lawnmower_odometry(hours: float, leg_m: float = 310.0, spacing_m: float = 40.0):
    """Keyframes at 1 s, 1 m/s, north-south legs joined by U-turns; a GPS fix at each leg end."""
    rng = np.random.default_rng(5)
    q = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
    steps: list[tuple[Odometry | None, bool, PositionFix | None]] = []
    total = int(hours * 3600)
    t, k, leg = 0.0, 0, 0
    east, north, yaw = 0.0, 0.0, math.pi / 2
    while k < total:
        for _ in range(int(leg_m)):
            t += 1.0
            k += 1
            north += math.sin(yaw)
            steps.append((Odometry(t, 1.0 + rng.normal(0, 0.02), rng.normal(0, 0.02), 0.0, q), True, None))
        steps.append((None, False, PositionFix(t, east + rng.normal(0, 1.7), north + rng.normal(0, 1.7), 1.7)))
        # U-turn: half circle of radius spacing/2 in ~63 one-second steps.
        n_turn = int(math.pi * spacing_m / 2)
        turn = math.pi / n_turn * (-1 if leg % 2 == 0 else 1)
        for _ in range(n_turn):
            t += 1.0
            k += 1
            steps.append((Odometry(t, 1.0, 0.0, turn, q), False, None))
            yaw += turn
            east += math.cos(yaw)
            north += math.sin(yaw)
        leg += 1
    return steps


def recompute(hours: float, full_batch: bool, levels: int = 64) -> dict[str, float]:
    """Time of the last global update (smoother solve + coverage replay from the window start)."""
    model = _model(levels)
    ws = Workspace.from_polygon(((-100.0, -100.0), (2000.0, -100.0), (2000.0, 500.0), (-100.0, 500.0)), 1.0)
    cmap = CoverageMap(model, ws, CoverageConfig(levels=levels))
    sm = TrajectorySmoother(EstimatorConfig(full_batch=full_batch), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=math.pi / 2)
    est = CoverageEstimator(sm, cmap)
    steps = _lawnmower_odometry(hours)
    last_fix = max(i for i, s in enumerate(steps) if s[2] is not None)
    for i, (odo, rec, fix) in enumerate(steps):
        if odo is not None:
            est.add_keyframe(odo, recording=rec)
        if fix is not None:
            est.add_position_fix(fix)
            # The window variant runs every update, as a mission does; full batch only needs the last one
            # to measure its cost (its graph holds every factor either way).
            if i == last_fix:
                t = time.perf_counter()
                stats = est.global_update()
                dt = time.perf_counter() - t
                assert stats is not None
                return {"hours": hours, "full_batch": full_batch, "keyframes": sm.num_keyframes,
                        "window_keyframes": stats.keyframes, "replayed_segments": stats.replayed_segments, "seconds": dt}
            if not full_batch:
                est.global_update()
    raise RuntimeError("no fix")


def map_memory(levels: int = 64, side_m: float = 2000.0, spacing_m: float = 40.0) -> dict[str, float]:
    """Build time and peak traced memory of a fully surveyed side × side map (per-pass, sigma 2 m).

    The compiled kernels are loaded first (on a small map), so the trace holds the model, the workspace
    and the map, not the compiler's one-time objects.
    """
    small = CoverageMap(_model(levels), Workspace.from_polygon(((0.0, 0.0), (50.0, 0.0), (50.0, 50.0), (0.0, 50.0)), 1.0),
                        CoverageConfig(levels=levels))
    small.record_segments([PoseBelief(0.0, 25.0, float(n), math.pi / 2, np.eye(2)) for n in range(50)])
    small.metrics()
    tracemalloc.start()
    model = _model(levels)
    ws = Workspace.from_polygon(((0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m)), 1.0)
    cmap = CoverageMap(model, ws, CoverageConfig(levels=levels))
    cov = np.eye(2) * 4.0
    t = time.perf_counter()
    for east in np.arange(spacing_m / 2, side_m, spacing_m):  # one pass at a time
        cmap.record_segments(
            [PoseBelief(0.0, float(east), float(north), math.pi / 2, cov) for north in np.arange(0.0, side_m + 1.0, 2.0)]
        )
    dt = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"levels": levels, "side_m": side_m, "cells": ws.cell_count, "tiles": cmap.tile_count,
            "map_bytes": cmap.memory_bytes(), "pool_bytes": cmap.pool_bytes(), "peak_traced_bytes": peak, "build_seconds": dt,
            "fraction_covered": cmap.metrics().fraction_covered}


def main() -> None:
    out: dict[str, object] = {"machine": machine_info()}
    tp = [throughput(k) for k in (64, 128)]
    out["throughput"] = tp
    print("coverage update throughput (per-pass, straight 3 km pass)")
    print(f"{'levels':>7} {'cell-updates':>13} {'s':>7} {'updates/s':>12} {'per segment':>12}")
    for r in tp:
        print(f"{r['levels']:>7} {r['cell_updates']:>13,} {r['seconds']:>7.3f} {r['cell_updates_per_s']:>12,.0f} "
              f"{r['per_segment_cell_updates_per_s']:>12,.0f}")
    rc = [recompute(h, fb) for h in (0.5, 2.0, 8.0) for fb in (False, True)]
    out["recompute"] = rc
    print("\nlast global update (smoother solve + coverage recompute from window start)")
    print(f"{'mission h':>9} {'mode':>11} {'keyframes':>9} {'window':>7} {'replayed':>8} {'s':>8}")
    for r in rc:
        mode = "full batch" if r["full_batch"] else "window"
        print(f"{r['hours']:>9} {mode:>11} {r['keyframes']:>9} {r['window_keyframes']:>7} {r['replayed_segments']:>8} {r['seconds']:>8.3f}")
    mem = map_memory()
    out["memory"] = mem
    print("\n2 km x 2 km map, fully surveyed (64 levels)")
    print(f"cells {mem['cells']:,}  tiles {mem['tiles']:,}  map {mem['map_bytes'] / 2**20:.0f} MiB  "
          f"peak traced {mem['peak_traced_bytes'] / 2**20:.0f} MiB  build {mem['build_seconds']:.1f} s  "
          f"covered {mem['fraction_covered']:.3f}")
    dest = REPO / "bench" / "out"
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "coverage.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {dest / 'coverage.json'}")


if __name__ == "__main__":
    main()
