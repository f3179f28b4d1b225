"""The adaptive sliding window against a full-batch recompute of the same mission."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleet.config import load_config
from simulation.runner import VehicleRun
from tests.conftest import REPO
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.smoother import TrajectorySmoother


@pytest.mark.slow
def test_window_matches_full_batch_on_a_mission() -> None:
    # A mission of several legs with a surfacing (GPS fixes, global updates) after each.
    cfg = load_config(REPO / "configs" / "single_auv.toml", ["mission.max_duration_s=2400"])
    model = SingleReadingModel.from_config(cfg)
    run = VehicleRun("auv1", cfg, cfg.vehicles["auv1"], model, np.random.default_rng(4), record_events=True)
    while not run.done:
        run.step()
    assert sum(1 for _, _, f in run.events if f is not None) >= 8
    v = cfg.vehicles["auv1"]
    # Replay the very same sensor stream into a full-batch estimator (no marginalisation, full recompute).
    full_cfg = dataclasses.replace(cfg.estimator, full_batch=True)
    sm = TrajectorySmoother(full_cfg, t0_s=0.0, east_m=v.start_east_m, north_m=v.start_north_m, yaw_rad=run.core.start_yaw_rad)
    full = CoverageEstimator(sm, CoverageMap(model, run.workspace, cfg.coverage))
    window_starts: list[int] = []
    for odo, rec, fix in run.events:
        full.add_keyframe(odo, recording=rec)
        if fix is not None:
            full.add_position_fix(fix)
            full.global_update()
    for u in run.estimator.updates:
        window_starts.append(u.window_start)
    a = run.estimator.coverage.mean_confidence_grid
    b = full.coverage.mean_confidence_grid
    mask = run.workspace.mask
    assert float(np.abs(a - b)[mask].mean()) <= 0.01
    pa = run.estimator.coverage.prob_covered_grid
    pb = full.coverage.prob_covered_grid
    assert float(np.abs(pa - pb)[mask].mean()) <= 0.01
    # The window moved, and the marginal covariance at its start agrees with the full graph's there.
    ws = run.estimator.smoother.window_start
    assert ws > 0 and max(window_starts) == ws
    ca = run.estimator.smoother.cov_pose(ws)
    cb = full.smoother.cov_pose(ws)
    assert np.linalg.norm(ca - cb) / np.linalg.norm(cb) < 0.05
    # And the newest pose agrees too.
    n = run.estimator.newest
    ba, bb = run.estimator.belief(n), full.belief(n)
    assert abs(ba.east_m - bb.east_m) < 0.05 and abs(ba.north_m - bb.north_m) < 0.05
