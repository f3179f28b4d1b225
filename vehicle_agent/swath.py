"""Which cells a side-scan reading sees, and at what cross-track range.

The sonar images the line perpendicular to the vehicle's heading. Between two consecutive poses it sweeps
the area between their two beam lines, so that area is filled completely: a cell belongs to the segment
from pose 0 to pose 1 when it lies ahead of (or on) pose 0's beam line and strictly behind pose 1's; the
fraction f at which the beam line passes it interpolates position, yaw and covariance. Consecutive
segments therefore tile a straight track with no gaps and no double counting, which is what crediting a
cell once per pass needs (:func:`segment_cells`).

The authors' own code instead stepped along the track every 0.5 m and updated the cells on the beam line at
each step (:func:`beam_line_cells`), so a cell is updated about twice per pass.

Cells are indexed on a global grid: cell (ix, iy) has its centre at ((ix + 0.5) c, (iy + 0.5) c) for cell
size c, in the local (east, north) frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

from vehicle_agent.beliefs import PoseBelief, wrap_angle

__all__ = ["CellReadings", "beam_line_cells", "column_range", "cross_track_sigma", "cross_track_sigma_nb", "segment_cells"]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CellReadings:
    """Cells seen by one reading (or one swept segment), with their cross-track mean range.

    Attributes:
        ix, iy: (n,) cell indices.
        mu_y_m: (n,) cross-track mean range of each cell from the sonar (signed, left positive).
        sigma_y_m: the cross-track standard deviation of the reading.
    """

    ix: IntArray
    iy: IntArray
    mu_y_m: FloatArray
    sigma_y_m: float

    @property
    def size(self) -> int:
        return int(self.ix.size)


def cross_track_sigma(cov_en_m2: FloatArray, yaw_rad: float) -> float:
    """sigma_y = sqrt(nᵀ Σ n) with n the unit normal to the heading (along-track marginalised out).

    With n = (-sin yaw, cos yaw): nᵀ Σ n = sxx sin² - 2 sxy sin cos + syy cos². The cross term's sign
    follows from n, not from the paper's eq. 49, whose angle is measured from north.
    """
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    var = cov_en_m2[0, 0] * s * s - 2.0 * cov_en_m2[0, 1] * s * c + cov_en_m2[1, 1] * c * c
    return math.sqrt(max(var, 0.0))


@njit(cache=True, nogil=True)
def cross_track_sigma_nb(c00: float, c01: float, c11: float, yaw_rad: float) -> float:
    """:func:`cross_track_sigma` for the compiled kernels (the same operations in the same order)."""
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    var = c00 * s * s - 2.0 * c01 * s * c + c11 * c * c
    return math.sqrt(max(var, 0.0))


@njit(cache=True, nogil=True)
def column_range(
    ce: float, e0: float, n0: float, a0x: float, a0y: float, e1: float, n1: float, a1x: float, a1y: float,
    iy_lo: int, iy_hi: int, cell_m: float,
) -> tuple[int, int]:
    """Rows of cell column ``ce`` that may lie ahead of beam line 0 and behind beam line 1 (inclusive range).

    A superset, by a margin far above round-off, of the rows whose centre passes the exact test of
    :func:`segment_cells` (u0 >= 0 and u1 < 0); the caller applies that test. Each condition is a half-line in
    the row's centre northing, or no condition when the line is nearly parallel to the column.
    """
    lo, hi = float(iy_lo), float(iy_hi)
    if abs(a0y) > 1e-9:  # u0 = a0x (ce - e0) + a0y (cn - n0) >= 0
        b = (n0 - a0x * (ce - e0) / a0y) / cell_m - 0.5
        margin = 1e-6 + 1e-9 * abs(b)
        if a0y > 0:
            lo = max(lo, math.floor(b - margin))
        else:
            hi = min(hi, math.ceil(b + margin))
    if abs(a1y) > 1e-9:  # u1 = a1x (ce - e1) + a1y (cn - n1) < 0
        b = (n1 - a1x * (ce - e1) / a1y) / cell_m - 0.5
        margin = 1e-6 + 1e-9 * abs(b)
        if a1y > 0:
            hi = min(hi, math.ceil(b + margin))
        else:
            lo = max(lo, math.floor(b - margin))
    return int(lo), int(hi)


def _cells_in_box(e_min: float, e_max: float, n_min: float, n_max: float, cell_m: float) -> tuple[IntArray, IntArray]:
    ix0, ix1 = math.floor(e_min / cell_m), math.floor(e_max / cell_m)
    iy0, iy1 = math.floor(n_min / cell_m), math.floor(n_max / cell_m)
    gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1), indexing="ij")
    return gx.ravel(), gy.ravel()


def segment_cells(b0: PoseBelief, b1: PoseBelief, *, cell_m: float, reach_m: float) -> CellReadings:
    """The cells swept between two poses' beam lines, each with its own cross-track mean range.

    The cross-track sigma is taken at the segment's middle (covariances change little over one keyframe).
    Cells farther than ``reach_m`` across track are left out.
    """
    e0, n0, e1, n1 = b0.east_m, b0.north_m, b1.east_m, b1.north_m
    dyaw = wrap_angle(b1.yaw_rad - b0.yaw_rad)
    a0 = (math.cos(b0.yaw_rad), math.sin(b0.yaw_rad))
    a1 = (math.cos(b1.yaw_rad), math.sin(b1.yaw_rad))
    # Bounding box of the quadrilateral between the two beam lines, out to reach_m on both sides.
    xs = [e0 - reach_m * a0[1], e0 + reach_m * a0[1], e1 - reach_m * a1[1], e1 + reach_m * a1[1]]
    ys = [n0 + reach_m * a0[0], n0 - reach_m * a0[0], n1 + reach_m * a1[0], n1 - reach_m * a1[0]]
    ix, iy = _cells_in_box(min(xs), max(xs), min(ys), max(ys), cell_m)
    ce = (ix + 0.5) * cell_m
    cn = (iy + 0.5) * cell_m
    u0 = a0[0] * (ce - e0) + a0[1] * (cn - n0)
    u1 = a1[0] * (ce - e1) + a1[1] * (cn - n1)
    inside = (u0 >= 0.0) & (u1 < 0.0)
    ix, iy, ce, cn, u0, u1 = ix[inside], iy[inside], ce[inside], cn[inside], u0[inside], u1[inside]
    f = u0 / (u0 - u1)
    yaw = b0.yaw_rad + f * dyaw
    pe = e0 + f * (e1 - e0)
    pn = n0 + f * (n1 - n0)
    mu = -np.sin(yaw) * (ce - pe) + np.cos(yaw) * (cn - pn)
    keep = np.abs(mu) <= reach_m
    cov_mid = 0.5 * (b0.cov_en_m2 + b1.cov_en_m2)
    sigma = cross_track_sigma(cov_mid, b0.yaw_rad + 0.5 * dyaw)
    return CellReadings(ix[keep], iy[keep], mu[keep], sigma)


def beam_line_cells(
    east_m: float, north_m: float, yaw_rad: float, sigma_y_m: float, *, cell_m: float, reach_m: float
) -> CellReadings:
    """The cells on one beam line: every cell the perpendicular line through the pose passes over.

    Points are laid along the line every quarter cell out to ``reach_m`` each side; each distinct cell hit is
    one reading, with the cross-track range of the cell's centre. The definition: the coverage map runs its
    compiled twin (``coverage_kernels._beam_line``, inside :func:`~vehicle_agent.coverage_kernels.sample_segment`),
    which the tests check against this one.
    """
    n_side = math.ceil(reach_m / (0.25 * cell_m))
    s = np.arange(-n_side, n_side + 1) * (0.25 * cell_m)
    ne, nn = -math.sin(yaw_rad), math.cos(yaw_rad)
    ix = np.floor((east_m + s * ne) / cell_m).astype(np.int64)
    iy = np.floor((north_m + s * nn) / cell_m).astype(np.int64)
    key = np.unique(np.stack([ix, iy], axis=1), axis=0)
    ix, iy = key[:, 0], key[:, 1]
    mu = ne * ((ix + 0.5) * cell_m - east_m) + nn * ((iy + 0.5) * cell_m - north_m)
    keep = np.abs(mu) <= reach_m
    return CellReadings(ix[keep], iy[keep], mu[keep], sigma_y_m)
