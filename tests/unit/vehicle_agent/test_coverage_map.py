"""The coverage map: MAX combination, swept-area fill, snapshots, sparse storage, consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import CoverageConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.swath import CellReadings, segment_cells
from vehicle_agent.workspace import Workspace

CURVE = SensorCurve.from_csv(FIELD_CURVE)
MODEL = SingleReadingModel(CURVE, ConfidenceLevels(64, 0.95))
RECT = ((0.0, 0.0), (100.0, 0.0), (100.0, 120.0), (0.0, 120.0))


def _map(pass_credit: str = "per-pass", polygon=RECT) -> CoverageMap:
    cfg = CoverageConfig(pass_credit=pass_credit)  # type: ignore[arg-type]
    return CoverageMap(MODEL, Workspace.from_polygon(polygon, 1.0), cfg)


def _pass(cmap: CoverageMap, east: float, sigma: float, *, north0: float = -10.0, north1: float = 130.0, step: float = 1.0,
          jitter: float = 0.0, rng: np.random.Generator | None = None) -> None:
    cov = np.eye(2) * sigma**2
    yaw = math.pi / 2  # heading north
    ns = np.arange(north0, north1 + 1e-9, step)
    prev = None
    for n in ns:
        e = east + (rng.normal(0, jitter) if rng is not None and jitter else 0.0)
        b = PoseBelief(0.0, e, float(n), yaw, cov)
        if prev is not None:
            cmap.record_segment(prev, b)
        prev = b
    cmap.end_pass()


def test_segments_tile_the_swept_area_without_gaps_or_overlap() -> None:
    rng = np.random.default_rng(0)
    counts: dict[tuple[int, int], int] = {}
    e, n, yaw = 10.0, 10.0, 0.3
    prev = PoseBelief(0, e, n, yaw, np.eye(2))
    for _ in range(60):
        yaw += rng.normal(0, 0.01)
        e += math.cos(yaw) * 0.9
        n += math.sin(yaw) * 0.9
        cur = PoseBelief(0, e, n, yaw, np.eye(2))
        c = segment_cells(prev, cur, cell_m=1.0, reach_m=30.0)
        for key in zip(c.ix.tolist(), c.iy.tolist(), strict=True):
            counts[key] = counts.get(key, 0) + 1
        prev = cur
    assert max(counts.values()) == 1, "a cell was swept twice within one pass"
    # Every cell well inside the swept band (10 m either side, away from the ends) was swept.
    for ix in range(20, 50):
        for iy in range(20, 50):
            ce, cn = ix + 0.5, iy + 0.5
            # distance to the path is small enough: check membership for cells near the path's middle part
            if abs(-math.sin(0.3) * (ce - 10) + math.cos(0.3) * (cn - 10)) < 10 and 8 < math.cos(0.3) * (ce - 10) + math.sin(0.3) * (cn - 10) < 45:
                assert counts.get((ix, iy), 0) == 1, (ix, iy)


def test_per_pass_credits_each_cell_once_per_pass() -> None:
    a, b = _map(), _map()
    _pass(a, 50.0, 1.0, step=1.0)
    _pass(b, 50.0, 1.0, step=0.25)  # four times as many poses: the same credit
    assert np.max(np.abs(a.prob_covered_grid - b.prob_covered_grid)) < 0.01
    assert a.metrics().mean_confidence == pytest.approx(b.metrics().mean_confidence, abs=1e-3)


def test_per_sample_updates_about_twice_per_pass() -> None:
    m = _map("per-sample")
    _pass(m, 50.0, 1.0)
    g = m.distribution(60, 60)  # 10 m from the track
    single = MODEL.exact([9.5], 1.0)[0]
    twice = 1 - (1 - single) ** 2
    assert np.allclose(g, twice, atol=0.02)


@settings(max_examples=40, deadline=None)
@given(
    mus=st.lists(st.floats(-40, 40), min_size=1, max_size=6),
    sigmas=st.lists(st.floats(0.0, 15.0), min_size=6, max_size=6),
)
def test_max_never_lowers_coverage(mus: list[float], sigmas: list[float]) -> None:
    m = _map()
    before = m.distribution(10, 10)
    for mu, sigma in zip(mus, sigmas, strict=False):
        m.apply(CellReadings(np.array([10]), np.array([10]), np.array([mu]), sigma))
        after = m.distribution(10, 10)
        assert np.all(after >= before - 1e-12)
        assert np.all((after >= 0) & (after <= 1))
        before = after


def test_snapshot_restore_round_trip_and_copy_on_write() -> None:
    m = _map()
    _pass(m, 30.0, 1.0)
    snap = m.snapshot()
    grid0 = m.prob_covered_grid.copy()
    dist0 = m.distribution(40, 60).copy()
    _pass(m, 52.0, 2.0)
    assert not np.allclose(m.distribution(40, 60), dist0)
    m.restore(snap)
    assert np.array_equal(m.prob_covered_grid, grid0)
    assert np.array_equal(m.distribution(40, 60), dist0)
    _pass(m, 52.0, 2.0)
    m.restore(snap)  # a snapshot can be restored more than once
    assert np.array_equal(m.distribution(40, 60), dist0)


def test_storage_is_sparse_for_a_2km_workspace() -> None:
    big = ((0.0, 0.0), (2000.0, 0.0), (2000.0, 2000.0), (0.0, 2000.0))
    m = _map(polygon=big)
    assert m.tile_count == 0
    _pass(m, 1000.0, 1.0, north0=0.0, north1=300.0)
    # One 300 m pass touches at most a few columns of 32-cell tiles.
    assert 0 < m.tile_count <= 3 * math.ceil(301 / 32) + 3
    assert m.memory_bytes() < 64 * 2**20


def test_metrics_and_completion() -> None:
    m = _map()
    assert m.metrics().fraction_covered == 0.0
    assert m.metrics().mean_confidence == pytest.approx(0.5)
    for east in np.arange(-15.0, 120.0, 10.0):
        _pass(m, float(east), 0.5)
    met = m.metrics()
    assert met.fraction_covered > 0.99 and met.complete
    assert 0.97 < met.mean_confidence <= 1.0


@pytest.mark.parametrize("sigma", [1.0, 2.5])
def test_truth_is_at_least_what_the_engine_claims(sigma: float) -> None:
    """Poses sampled from the belief the engine was given cover at least what it claims, within MC error.

    The engine's claim of how many cells are covered is the expected covered fraction, the mean of
    P(W >= w_th); and every cell it counts as covered (P(W >= w_th) >= P2) must be truly covered at least a
    fraction P2 of the time.
    """
    tracks = [20.0, 40.0, 60.0, 80.0]
    m = _map()
    for e in tracks:
        _pass(m, e, sigma)
    mask = m.workspace.mask
    p = m.prob_covered_grid[mask].astype(np.float64)
    rng = np.random.default_rng(11)
    n_samples = 400
    ws = m.workspace
    ce = (np.arange(ws.shape[0]) + ws.ix0 + 0.5)[:, None] * np.ones(ws.shape[1])[None, :]
    hits = np.zeros(int(mask.sum()))
    fractions = []
    for _ in range(n_samples):
        conf = np.full(ws.shape, 0.5)
        for e in tracks:
            offset = rng.normal(0.0, sigma)  # one error per pass: readings within a pass are correlated
            conf = np.maximum(conf, CURVE(ce - (e + offset)))
        covered = conf[mask] >= 0.95
        hits += covered
        fractions.append(float(covered.mean()))
    truth = float(np.mean(fractions))
    se = float(np.std(fractions) / math.sqrt(n_samples))
    assert truth >= float(p.mean()) - 3 * se - 1e-3, (truth, float(p.mean()))
    freq = hits / n_samples
    for p2 in (0.5, 0.9):
        counted = p >= p2
        assert counted.any()
        assert float(freq[counted].min()) >= p2 - 3 * math.sqrt(p2 * (1 - p2) / n_samples) - 0.01


@pytest.mark.parametrize("polygon", [RECT, ((-37.0, -61.0), (45.0, -61.0), (45.0, 14.0), (-37.0, 14.0))])
def test_the_probability_grid_is_each_cells_own_stored_distribution(polygon) -> None:  # type: ignore[no-untyped-def]
    """The grid gathered tile by tile equals each cell's P(W >= w_th) read on its own, including cells of tiles
    never touched (zero) and a workspace box that starts off the tile grid at negative coordinates."""
    cmap = _map(polygon=polygon)
    east0 = float(min(x for x, _ in polygon))
    north0, north1 = float(min(y for _, y in polygon)), float(max(y for _, y in polygon))
    _pass(cmap, east0 + 12.0, 1.5, north0=north0 - 5.0, north1=north1 + 5.0)
    grid = np.asarray(cmap.prob_covered_grid)
    ws, th = cmap.workspace, cmap.levels.th_index
    want = np.zeros(grid.shape, dtype=np.float32)
    for gx in range(grid.shape[0]):
        for gy in range(grid.shape[1]):
            want[gx, gy] = np.float32(cmap.distribution(gx + ws.ix0, gy + ws.iy0)[th])
    assert np.any(want > 0.5) and np.any(want == 0.0)
    np.testing.assert_allclose(grid, want, rtol=0.0, atol=1e-7)  # a stored step is 1.5e-5
