"""The simulator's ground-truth coverage (a compiled kernel) against the NumPy code it replaced.

The reference is that code: the cells of :func:`vehicle_agent.swath.segment_cells` at the true poses (no
sigma), the curve by ``np.interp``, and ``np.maximum.at`` into the grid. The kernel must touch the same
cells and give the same float32 values; a value may differ by one float32 step at most, where a 1-ulp
difference of a sine in the swath geometry (libm's against NumPy's) lands on a rounding boundary.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest

from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.coverage_kernels import _interp_right
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.swath import segment_cells
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

CURVE = SensorCurve.from_csv(FIELD_CURVE)
_ZERO = np.zeros((2, 2))


def _reference(tc: TruthCoverage, poses: list[tuple[float, float, float]]) -> npt.NDArray[np.float32]:
    grid = np.full(tc.workspace.shape, 0.5, dtype=np.float32)
    nx, ny = tc.workspace.shape
    for (e0, n0, y0), (e1, n1, y1) in itertools.pairwise(poses):
        cells = segment_cells(PoseBelief(0.0, e0, n0, y0, _ZERO), PoseBelief(0.0, e1, n1, y1, _ZERO),
                              cell_m=tc.workspace.cell_m, reach_m=CURVE.max_range_m + 1.0)
        gx, gy = cells.ix - tc.workspace.ix0, cells.iy - tc.workspace.iy0
        inw = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
        np.maximum.at(grid, (gx[inw], gy[inw]), CURVE(cells.mu_y_m[inw]).astype(np.float32))
    return grid


def _poses(rng: np.random.Generator, n: int, heading: float, turn: float) -> list[tuple[float, float, float]]:
    """A wandering track that starts inside the workspace below and may leave it."""
    e, nn, yaw = rng.uniform(40, 160), rng.uniform(60, 200), heading
    out = []
    for _ in range(n):
        out.append((e, nn, wrap_angle(yaw)))
        yaw += rng.normal(0.0, turn)
        d = rng.uniform(0.3, 1.6)
        e += d * math.cos(yaw)
        nn += d * math.sin(yaw)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_kernel_gives_the_numpy_truth_map(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # A workspace off the origin, half a cell off the grid lines' multiples, so the box clipping is exercised.
    ws = Workspace.from_polygon(((30.0, 50.0), (190.0, 50.0), (190.0, 260.0), (30.0, 260.0)), 1.0)
    tc = TruthCoverage(CURVE, ws, 0.95)
    heading = [0.0, math.pi / 2, -math.pi / 2, 2.5, 0.8, -2.2][seed]
    poses = _poses(rng, 300, heading, [0.0, 0.02, 0.3][seed % 3])
    for (e0, n0, y0), (e1, n1, y1) in itertools.pairwise(poses):
        tc.record_segment(e0, n0, y0, e1, n1, y1)
    ref = _reference(tc, poses)
    swept = ref != np.float32(0.5)
    assert swept.sum() > 2000  # the track did cover something
    np.testing.assert_array_equal(tc.confidence != np.float32(0.5), swept)
    step = np.spacing(np.abs(ref)).astype(np.float32)
    assert np.all(np.abs(tc.confidence - ref) <= step)
    assert np.mean(tc.confidence == ref) > 0.999


def test_the_compiled_interpolation_is_numpy_interp() -> None:
    rng = np.random.default_rng(7)
    xp, fp = np.ascontiguousarray(CURVE.y_m, dtype=np.float64), np.ascontiguousarray(CURVE.confidence)
    x = np.concatenate([rng.uniform(0.0, xp[-1] * 1.2, 20000), xp, np.nextafter(xp, np.inf), [xp[-1] * 3]])
    want = np.interp(x, xp, fp, right=0.5)
    got = np.array([_interp_right(float(v), xp, fp, 0.5) for v in x])
    np.testing.assert_array_equal(got, want)
