"""The sliding-window coverage estimator: the map follows the window, however the window moves."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from fleet.config import CoverageConfig, EstimatorConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import Odometry, PositionFix
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.smoother import TrajectorySmoother
from vehicle_agent.workspace import Workspace

MODEL = SingleReadingModel(SensorCurve.from_csv(FIELD_CURVE), ConfidenceLevels(64, 0.95))
Q_ODO = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
WS = Workspace.from_polygon(((-60.0, -20.0), (160.0, -20.0), (160.0, 420.0), (-60.0, 420.0)), 1.0)


def _estimator(cap: int = 1800, **coverage: object) -> CoverageEstimator:
    sm = TrajectorySmoother(EstimatorConfig(max_window_keyframes=cap), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=math.pi / 2)
    return CoverageEstimator(sm, CoverageMap(MODEL, WS, CoverageConfig(**coverage)))  # type: ignore[arg-type]


def _lawnmower(seed: int, legs: int = 3, leg: int = 380, spacing: float = 40.0):
    """(odometry, recording, fix or None) per keyframe: north-south legs, a fix at the end of each."""
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(Q_ODO)
    east, north, yaw, t = 0.0, 0.0, math.pi / 2, 0.0
    out: list[tuple[Odometry, bool, PositionFix | None]] = []
    for i in range(legs):
        for j in range(leg):
            t += 1.0
            e = chol @ rng.normal(size=3)
            east += math.cos(yaw)
            north += math.sin(yaw)
            fix = PositionFix(t, east + rng.normal(0, 1.7), north + rng.normal(0, 1.7), 1.7) if j == leg - 1 else None
            out.append((Odometry(t, 1.0 + e[0], e[1], e[2], Q_ODO), True, fix))
        n_turn = int(math.pi * spacing / 2)
        turn = math.pi / n_turn * (-1 if i % 2 == 0 else 1)
        for _ in range(n_turn):
            t += 1.0
            yaw += turn
            east += math.cos(yaw)
            north += math.sin(yaw)
            out.append((Odometry(t, 1.0, 0.0, turn, Q_ODO), False, None))
    return out


def _run(est: CoverageEstimator, steps, *, fixes: bool = True) -> None:
    for odo, rec, fix in steps:
        est.add_keyframe(odo, recording=rec)
        if fix is not None and fixes:
            est.add_position_fix(fix)
            est.global_update()


def _levels(m: CoverageMap) -> npt.NDArray[np.float64]:
    nx, ny = m.workspace.shape
    return np.array([[m.distribution(m.workspace.ix0 + i, m.workspace.iy0 + j) for j in range(0, ny, 3)] for i in range(0, nx, 3)])


def test_the_window_cap_moves_the_snapshot_without_changing_the_map() -> None:
    steps = _lawnmower(1, legs=2)
    capped, free = _estimator(cap=100), _estimator()
    _run(capped, steps, fixes=False)
    _run(free, steps, fixes=False)
    assert capped.smoother.window_size <= 100 and capped.smoother.window_start > 600
    np.testing.assert_array_equal(capped.coverage.mean_confidence_grid, free.coverage.mean_confidence_grid)
    # A fix a kilometre wide changes nothing: the replay from the moved snapshot rebuilds the same map.
    b = capped.belief()
    for est in (capped, free):
        est.add_position_fix(PositionFix(b.t_s, b.east_m, b.north_m, 1e4))
        est.global_update()
    diff = np.abs(capped.coverage.mean_confidence_grid - free.coverage.mean_confidence_grid)
    assert float(diff.max()) < 1e-4


def test_a_capped_window_gives_nearly_the_map_of_an_uncapped_one() -> None:
    """A cap shorter than a leg leaves the leg's start as dead reckoning placed it: the figures barely move."""
    steps = _lawnmower(2)
    capped, free = _estimator(cap=200), _estimator()
    _run(capped, steps)
    _run(free, steps)
    assert max(u.keyframes for u in capped.updates) <= 200 < max(u.keyframes for u in free.updates)
    mc, mf = capped.coverage.metrics(), free.coverage.metrics()
    assert abs(mc.fraction_covered - mf.fraction_covered) < 0.02  # 0.0074 measured
    assert abs(mc.mean_confidence - mf.mean_confidence) < 0.005  # 0.0019 measured
