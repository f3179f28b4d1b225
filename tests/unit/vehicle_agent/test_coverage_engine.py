"""The compiled coverage engine against a straightforward reference: the per-segment map it replaced.

``ReferenceMap`` is the map as it was before the engine was batched: one segment at a time, cells from
:func:`vehicle_agent.swath.segment_cells`, one blended table per reading (:meth:`SingleReadingModel.lookup`),
tiles in a dict. The engine must give the same map on random tracks: every stored level within one
quantum (1/65535) — the float32 arithmetic is the same, so a quantum can only come from a 1-ulp difference
of a sine in the swath geometry landing on a rounding boundary — and the same cells updated.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from fleet.config import CoverageConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.coverage_map import CoverageMap, TrackArrays
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.swath import CellReadings, beam_line_cells, cross_track_sigma, segment_cells
from vehicle_agent.workspace import Workspace

CURVE = SensorCurve.from_csv(FIELD_CURVE)
MODEL = SingleReadingModel(CURVE, ConfidenceLevels(64, 0.95))
_Q = 65535.0
QUANTUM = 1.0 / _Q


def _python_samples(
    b0: PoseBelief, b1: PoseBelief, carry: float, cfg: CoverageConfig, model: SingleReadingModel,
    apply: Callable[[CellReadings], int],
) -> tuple[int, float]:
    """Per-sample crediting of one segment in Python: a beam line every ``sample_step_m`` of arc length from
    ``carry`` on, each reading handed to ``apply``; (cells updated, the carry after it)."""
    step = cfg.sample_step_m
    length = math.hypot(b1.east_m - b0.east_m, b1.north_m - b0.north_m)
    s, done = step - carry, 0
    if length <= 0.0:
        return 0, carry
    dyaw = wrap_angle(b1.yaw_rad - b0.yaw_rad)
    while s < length:
        f = s / length
        yaw = b0.yaw_rad + f * dyaw
        sigma = cross_track_sigma((1.0 - f) * b0.cov_en_m2 + f * b1.cov_en_m2, yaw)
        done += apply(beam_line_cells(
            b0.east_m + f * (b1.east_m - b0.east_m), b0.north_m + f * (b1.north_m - b0.north_m), yaw, sigma,
            cell_m=cfg.cell_m, reach_m=model.reach_m(sigma),
        ))
        s += step
    return done, length - (s - step)


class ReferenceMap:
    """The per-segment coverage map (dict of uint16 tiles, float32 dense grids) the engine replaced."""

    def __init__(self, model: SingleReadingModel, ws: Workspace, cfg: CoverageConfig) -> None:
        self.model, self.ws, self.cfg, self.levels, self.tile = model, ws, cfg, model.levels, cfg.tile_cells
        nx, ny = ws.shape
        self.lo, self.hi = (ws.ix0, ws.iy0), (ws.ix0 + nx, ws.iy0 + ny)
        self.tiles: dict[tuple[int, int], npt.NDArray[np.uint16]] = {}
        self.p_th = np.zeros((nx, ny), dtype=np.float32)
        self.mean = np.full((nx, ny), 0.5, dtype=np.float32)
        self.carry = cfg.sample_step_m
        self.updates = 0

    def record_segment(self, b0: PoseBelief, b1: PoseBelief) -> int:
        if self.cfg.pass_credit == "per-pass":
            sigma = cross_track_sigma(0.5 * (b0.cov_en_m2 + b1.cov_en_m2), b0.yaw_rad)
            return self.apply(segment_cells(b0, b1, cell_m=self.cfg.cell_m, reach_m=self.model.reach_m(sigma)))
        done, self.carry = _python_samples(b0, b1, self.carry, self.cfg, self.model, self.apply)
        return done

    def apply(self, r: CellReadings) -> int:
        ix, iy, mu = r.ix, r.iy, r.mu_y_m
        inb = (ix >= self.lo[0]) & (ix < self.hi[0]) & (iy >= self.lo[1]) & (iy < self.hi[1])
        ix, iy, mu = ix[inb], iy[inb], mu[inb]
        if ix.size == 0:
            return 0
        g = self.model.lookup(mu, r.sigma_y_m)
        live = g[:, 0] > 0.0
        ix, iy, g = ix[live], iy[live], g[live]
        t = self.tile
        for i in range(ix.size):
            key = (int(ix[i]) // t, int(iy[i]) // t)
            tile = self.tiles.setdefault(key, np.zeros((t, t, self.levels.count), dtype=np.uint16))
            old = tile[ix[i] % t, iy[i] % t]
            og = old.astype(np.float32) * np.float32(1.0 / _Q)
            comb = og + g[i] - og * g[i]
            new = np.maximum(np.rint(comb * np.float32(_Q)).astype(np.uint16), old)
            tile[ix[i] % t, iy[i] % t] = new
            gx, gy = ix[i] - self.ws.ix0, iy[i] - self.ws.iy0
            gq = new.astype(np.float64) * (1.0 / _Q)
            self.p_th[gx, gy] = gq[self.levels.th_index]
            self.mean[gx, gy] = self.levels.mean(gq)
        self.updates += int(ix.size)
        return int(ix.size)

    def end_pass(self) -> None:
        self.carry = self.cfg.sample_step_m

    def dense(self) -> npt.NDArray[np.float64]:
        """(nx, ny, K) every cell's distribution over the workspace box."""
        nx, ny = self.ws.shape
        out = np.zeros((nx, ny, self.levels.count))
        t = self.tile
        for (tx, ty), tile in self.tiles.items():
            for lx in range(t):
                gx = tx * t + lx - self.ws.ix0
                if 0 <= gx < nx:
                    gy0 = ty * t - self.ws.iy0
                    a, b = max(gy0, 0), min(gy0 + t, ny)
                    if a < b:
                        out[gx, a:b] = tile[lx, a - gy0 : b - gy0] / _Q
        return out


def _dense(m: CoverageMap) -> npt.NDArray[np.float64]:
    nx, ny = m.workspace.shape
    return np.array([[m.distribution(m.workspace.ix0 + i, m.workspace.iy0 + j) for j in range(ny)] for i in range(nx)])


def _track(rng: np.random.Generator, n: int, *, heading: float, turn: float, step: float, sigma_max: float) -> list[PoseBelief]:
    """A random track over a 120 m square: wandering heading, a random covariance growing and shrinking."""
    e, nn, yaw = rng.uniform(20, 100), rng.uniform(20, 100), heading
    out = []
    s0 = rng.uniform(0.0, sigma_max)
    for i in range(n):
        a = rng.normal(size=(2, 2))
        c = a @ a.T
        c *= (s0 * (1 + 0.5 * math.sin(i / 7.0))) ** 2 / max(np.trace(c), 1e-9)
        out.append(PoseBelief(float(i), e, nn, wrap_angle(yaw), c))
        yaw += rng.normal(0.0, turn)
        d = step * rng.uniform(0.2, 1.5)
        e += d * math.cos(yaw)
        nn += d * math.sin(yaw)
    return out


RECT = ((0.0, 0.0), (120.0, 0.0), (120.0, 120.0), (0.0, 120.0))


def _pair(pass_credit: str = "per-pass") -> tuple[CoverageMap, ReferenceMap]:
    cfg = CoverageConfig(pass_credit=pass_credit)  # type: ignore[arg-type]
    ws = Workspace.from_polygon(RECT, 1.0)
    return CoverageMap(MODEL, ws, cfg), ReferenceMap(MODEL, ws, cfg)


def _assert_same(m: CoverageMap, ref: ReferenceMap) -> None:
    a, b = _dense(m), ref.dense()
    diff = np.abs(a - b)
    assert float(diff.max()) <= QUANTUM + 1e-12, float(diff.max()) * _Q
    assert float((diff > 0).mean()) < 1e-3  # a quantum off is rare
    assert float(np.abs(m.prob_covered_grid - ref.p_th).max()) <= QUANTUM + 1e-7
    assert float(np.abs(m.mean_confidence_grid - ref.mean).max()) <= 2e-6
    assert m.updates == ref.updates


@pytest.mark.parametrize("seed", range(6))
def test_batched_sweep_matches_the_per_segment_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m, ref = _pair()
    heading = [0.0, math.pi / 2, math.pi / 4, -2.0, 3.0, 1.0][seed]
    for _ in range(3):  # three passes that cross each other: cells credited by several segments
        track = _track(rng, 80, heading=heading + rng.normal(0, 0.5), turn=[0.0, 0.02, 0.2][seed % 3],
                       step=1.0, sigma_max=[0.0, 0.04, 1.0, 3.0, 8.0, 15.0][seed])
        m.record_segments(track)
        for b0, b1 in itertools.pairwise(track):
            ref.record_segment(b0, b1)
    _assert_same(m, ref)


def test_one_segment_at_a_time_and_a_recorded_mask_match_the_reference() -> None:
    rng = np.random.default_rng(42)
    m, ref = _pair()
    track = _track(rng, 120, heading=0.7, turn=0.1, step=0.8, sigma_max=2.5)
    rec = rng.random(len(track) - 1) < 0.7
    half = 60
    for i in range(half):
        if rec[i]:
            m.record_segment(track[i], track[i + 1])
    m.record_track(TrackArrays.from_beliefs(track[half:]), recorded=rec[half:])
    for i in range(len(track) - 1):
        if rec[i]:
            ref.record_segment(track[i], track[i + 1])
    _assert_same(m, ref)


def test_per_sample_crediting_matches_the_reference() -> None:
    rng = np.random.default_rng(7)
    m, ref = _pair("per-sample")
    for _ in range(2):
        track = _track(rng, 60, heading=rng.uniform(-3, 3), turn=0.05, step=1.3, sigma_max=2.0)
        for b0, b1 in itertools.pairwise(track):
            m.record_segment(b0, b1)
            ref.record_segment(b0, b1)
        m.end_pass()
        ref.end_pass()
    _assert_same(m, ref)


class _PythonSamples(CoverageMap):
    """The map with per-sample crediting as it was before its compiled kernel: a loop over the samples in
    Python, each beam line's cells from :func:`beam_line_cells` combined by :meth:`CoverageMap.apply`."""

    def _record_samples(self, b0: PoseBelief, b1: PoseBelief) -> int:
        done, self._carry_m = _python_samples(b0, b1, self._carry_m, self.cfg, self.model, self.apply)
        return done


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_per_sample_loop_is_the_python_loop_bit_for_bit(seed: int) -> None:
    # Fresh models, so that table slices are built on demand mid-segment; a small pool, so that it grows.
    cfg = CoverageConfig(pass_credit="per-sample")
    ws = Workspace.from_polygon(RECT, 1.0)
    fast = CoverageMap(SingleReadingModel(CURVE, ConfidenceLevels(64, 0.95)), ws, cfg)
    slow = _PythonSamples(SingleReadingModel(CURVE, ConfidenceLevels(64, 0.95)), ws, cfg)
    rng = np.random.default_rng(100 + seed)
    for _ in range(3):
        track = _track(rng, 50, heading=rng.uniform(-3, 3), turn=[0.0, 0.05, 0.3, 0.1][seed], step=1.3,
                       sigma_max=[0.0, 1.0, 4.0, 12.0][seed])
        for b0, b1 in itertools.pairwise(track):
            assert fast.record_segment(b0, b1) == slow.record_segment(b0, b1)
            assert fast._carry_m == slow._carry_m
        fast.end_pass()
        slow.end_pass()
    np.testing.assert_array_equal(_dense(fast), _dense(slow))
    np.testing.assert_array_equal(fast.mean_confidence_grid, slow.mean_confidence_grid)
    np.testing.assert_array_equal(fast.prob_covered_grid, slow.prob_covered_grid)
    assert fast.updates == slow.updates > 0


def test_snapshots_stay_intact_while_the_pool_is_reused() -> None:
    """Copy-on-write: a snapshot's tiles never change, however often the map restores and rewrites."""
    rng = np.random.default_rng(3)
    m, _ = _pair()
    first = _track(rng, 60, heading=0.0, turn=0.05, step=1.0, sigma_max=1.0)
    m.record_segments(first)
    snap = m.snapshot()
    at_snap = _dense(m)
    grid_at_snap = m.prob_covered_grid.copy()
    for _ in range(4):
        m.restore(snap)
        m.record_segments(_track(rng, 60, heading=rng.uniform(-3, 3), turn=0.05, step=1.0, sigma_max=2.0))
    m.restore(snap)
    np.testing.assert_array_equal(_dense(m), at_snap)
    np.testing.assert_array_equal(m.prob_covered_grid, grid_at_snap)
    # A reference that saw only the first track agrees with the restored map.
    ref = ReferenceMap(MODEL, m.workspace, m.cfg)
    for b0, b1 in itertools.pairwise(first):
        ref.record_segment(b0, b1)
    ref.updates = m.updates = 0
    _assert_same(m, ref)


def test_levels_above_the_curve_are_not_stored_and_read_as_zero() -> None:
    assert MODEL.stored_levels < MODEL.levels.count
    m, _ = _pair()
    m.record_segments(_track(np.random.default_rng(1), 30, heading=0.0, turn=0.0, step=1.0, sigma_max=0.5))
    d = _dense(m)
    assert d.shape[-1] == MODEL.levels.count
    assert np.all(d[..., MODEL.stored_levels :] == 0.0)
    assert float(d[..., 0].max()) > 0.5
