"""The sliding-window coverage estimator: the map follows the window, however the window moves."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from fleet.config import CoverageConfig, EstimatorConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import Odometry, PositionFix
from vehicle_agent.coverage_estimator import CoverageEstimator, _rows
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.smoother import TrajectorySmoother, WindowTrack
from vehicle_agent.workspace import Workspace

MODEL = SingleReadingModel(SensorCurve.from_csv(FIELD_CURVE), ConfidenceLevels(64, 0.95))
Q_ODO = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
WS = Workspace.from_polygon(((-60.0, -20.0), (160.0, -20.0), (160.0, 420.0), (-60.0, 420.0)), 1.0)


def _estimator(cap: int = 1800, **coverage: object) -> CoverageEstimator:
    sm = TrajectorySmoother(EstimatorConfig(max_window_keyframes=cap), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=math.pi / 2)
    return CoverageEstimator(sm, CoverageMap(MODEL, WS, CoverageConfig(**coverage)))  # type: ignore[arg-type]


def _lawnmower(seed: int, legs: int = 3, leg: int = 380, spacing: float = 40.0, fixes: int = 1):
    """(odometry, recording, fix or None) per keyframe: north-south legs, ``fixes`` fixes 5 s apart at the
    end of each."""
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
            last = leg - 1 - j
            at_fix = last % 5 == 0 and last < 5 * fixes
            fix = PositionFix(t, east + rng.normal(0, 1.7), north + rng.normal(0, 1.7), 1.7) if at_fix else None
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


# ---------------------------------------------------------------------------------------------- partial recompute


class FullRecompute(CoverageEstimator):
    """The recompute as it was: every window segment replayed from the snapshot with the new beliefs."""

    def _recompute_moved(self, old: int, new: int, track: WindowTrack) -> tuple[int, int, WindowTrack]:
        end = old + len(track) - 1
        rec = self._rec(old, end)
        self.coverage.restore(self._snap)
        self.coverage.record_track(_rows(track, 0, new - old + 1), rec[: new - old])
        snap = self.coverage.snapshot()
        self.coverage.record_track(_rows(track, new - old, len(track)), rec[new - old :])
        self._snap, self._snap_k = snap, new
        return int(rec.sum()), -1, track


def _pair(tol: float, cap: int = 1800) -> tuple[CoverageEstimator, CoverageEstimator]:
    def make(cls: type[CoverageEstimator], **cov: object) -> CoverageEstimator:
        sm = TrajectorySmoother(EstimatorConfig(max_window_keyframes=cap), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=math.pi / 2)
        return cls(sm, CoverageMap(MODEL, WS, CoverageConfig(**cov)))  # type: ignore[arg-type]

    return make(CoverageEstimator, recompute_tolerance_m=tol), make(FullRecompute)


def _compare(tol: float, seed: int, cap: int = 1800, fixes: int = 1) -> tuple[float, float, float, int]:
    """Run a mission through a partial and a full recompute; over every global update the worst (max
    |dP(W >= w_th)|, mean |dP|, fraction of cells with |dP| > 0.1), and the cells recomputed."""
    part, full = _pair(tol, cap)
    worst_p = mean_p = jumped = 0.0
    recomputed = 0
    mask = WS.mask
    for odo, rec, fix in _lawnmower(seed, legs=4, fixes=fixes):
        for est in (part, full):
            est.add_keyframe(odo, recording=rec)
        if fix is None:
            continue
        for est in (part, full):
            est.add_position_fix(fix)
            stats = est.global_update()
            assert stats is not None
        cells = part.updates[-1].recomputed_cells
        recomputed += cells if cells >= 0 else int(mask.size)
        dp = np.abs(part.coverage.prob_covered_grid - full.coverage.prob_covered_grid)[mask]
        worst_p, mean_p = max(worst_p, float(dp.max())), max(mean_p, float(dp.mean()))
        jumped = max(jumped, float((dp > 0.1).mean()))
    return worst_p, mean_p, jumped, recomputed


def test_partial_recompute_with_no_tolerance_is_the_full_recompute() -> None:
    for seed, cap, fixes in ((3, 1800, 1), (4, 300, 4)):
        worst_p, _, _, _ = _compare(0.0, seed, cap, fixes)
        assert worst_p == 0.0


def test_the_recompute_tolerance_bounds_the_map_change() -> None:
    """5 cm, four fixes per surfacing: cells whose segments moved less keep their values. Against the full
    recompute the map moves little on average (measured: mean |dP| 4e-4); only cells at a pass's first or
    last beam line can take a whole reading more or less (measured: 0.1 % of the cells by more than 0.1)."""
    _, mean_p, jumped, recomputed = _compare(0.05, 5, fixes=4)
    assert mean_p < 2e-3 and jumped < 0.01, (mean_p, jumped)
    _, _, _, recomputed_0 = _compare(0.0, 5, fixes=4)
    assert recomputed < recomputed_0, (recomputed, recomputed_0)
