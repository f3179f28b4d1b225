"""The coverage map's compiled kernels (numba): sweep a run of segments, combine readings into tiles.

The kernels work on the map's plain arrays: the tile pool (``pool`` (slots, T, T, K') uint16, ``owned``
per slot, a stack of ``free`` slots and its height ``nfree``), the tile ``index`` (tiles x, tiles y) of pool
slots (-1 where none), the dense ``mean`` confidence grid, and the integer geometry ``geo`` (indexed by the
``G_*`` constants). Each combines a reading cell by cell in segment order, so a run gives exactly what
applying its segments one at a time does (``tests/unit/vehicle_agent/test_coverage_engine.py`` holds the
per-segment reference).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from vehicle_agent.reading_model import slice_index, table_at, table_blend, table_rows
from vehicle_agent.swath import column_range, cross_track_sigma_nb

__all__ = [
    "G_T0X",
    "G_T0Y",
    "SWEEP_ALL",
    "SWEEP_MARK",
    "SWEEP_MASKED",
    "Q",
    "apply_cells",
    "gather_level",
    "restore_cells",
    "sample_segment",
    "sweep",
    "truth_segment",
]

Q = 65535.0
F32Array = npt.NDArray[np.float32]
U16Array = npt.NDArray[np.uint16]
I32Array = npt.NDArray[np.int32]
I64Array = npt.NDArray[np.int64]
F64Array = npt.NDArray[np.float64]
U8Array = npt.NDArray[np.uint8]
_Q = Q

SWEEP_ALL, SWEEP_MASKED, SWEEP_MARK = 0, 1, 2  # what the sweep kernel does with each swept cell
_SWEEP_MASKED, _SWEEP_MARK = SWEEP_MASKED, SWEEP_MARK
# Integer geometry handed to the kernels, by index.
_G_LO0, _G_LO1, _G_HI0, _G_HI1, _G_T0X, _G_T0Y, _G_WX0, _G_WY0, _G_NX, _G_NY, _G_TILE, _G_TH = range(12)
G_T0X, G_T0Y = _G_T0X, _G_T0Y


@njit(cache=True, nogil=True)
def gather_level(pool: U16Array, index: I32Array, geo: I64Array, level: int, out: U16Array) -> None:
    """``out`` (nx, ny) ← stored level ``level`` of every workspace-box cell that has a tile.

    Tile by tile, so that no cell costs an integer division and a missing tile is skipped whole.
    """
    t = geo[_G_TILE]
    nx, ny, wx0, wy0 = geo[_G_NX], geo[_G_NY], geo[_G_WX0], geo[_G_WY0]
    for tx in range(wx0 // t, (wx0 + nx - 1) // t + 1):
        ix0, ix1 = max(tx * t, wx0), min((tx + 1) * t, wx0 + nx)
        for ty in range(wy0 // t, (wy0 + ny - 1) // t + 1):
            slot = index[tx - geo[_G_T0X], ty - geo[_G_T0Y]]
            if slot < 0:
                continue
            iy0, iy1 = max(ty * t, wy0), min((ty + 1) * t, wy0 + ny)
            for ix in range(ix0, ix1):
                lx, gx = ix - tx * t, ix - wx0
                for iy in range(iy0, iy1):
                    out[gx, iy - wy0] = pool[slot, lx, iy - ty * t, level]


@njit(cache=True, nogil=True, fastmath={"reassoc", "nsz"})
def _weighted_sum(row: U16Array, w: F64Array) -> float:
    """sum_k (row_k / 65535) w_k, in float64; summed in any order (as BLAS does), so it vectorises."""
    acc = 0.0
    for k in range(row.shape[0]):
        acc += (np.float64(row[k]) * (1.0 / _Q)) * w[k]
    return acc


@njit(cache=True, nogil=True)
def _writable(
    tx: int, ty: int, pool: U16Array, index: I32Array, owned: U8Array, free: I32Array,
    nfree: I64Array,
) -> U16Array:
    """The (T, T, K') tile at index (tx, ty), taken from the free slots (zeroed, or copied from the tile a
    snapshot shares) unless the map owns it already."""
    slot = index[tx, ty]
    if slot < 0 or owned[slot] == 0:
        nfree[0] -= 1
        new = free[nfree[0]]
        dst = pool[new]
        if slot < 0:
            dst[:] = 0
        else:
            dst[:] = pool[slot]
        index[tx, ty] = new
        owned[new] = 1
        return dst
    return pool[slot]


@njit(cache=True, nogil=True)
def _gains(flat: F32Array, at: tuple[bool, int, int, int, int, np.float32, np.float32, np.float32]) -> bool:
    """Whether the reading located by ``at`` (:func:`table_rows`) raises the lowest level at all."""
    ok, pr, qr, rr, tr, a, b, f = at
    if not ok:
        return False
    lo0 = a * flat[pr, 0] + b * flat[rr, 0]
    return bool(lo0 + (a * flat[qr, 0] + b * flat[tr, 0] - lo0) * f > 0.0)


@njit(cache=True, nogil=True)
def _set_mean(mean: F32Array, row: U16Array, gx: int, gy: int, mean_w: F64Array, geo: I64Array) -> None:
    """The mean grid at workspace cell (gx, gy) from the cell's ``row``; nothing outside the workspace box
    (the stored margin, or gx = -1: no cell).

    The loops that combine readings set a cell's mean one combined cell later (and the last one's after the
    loop): read back at once, the row's fresh vector stores stall the weighted sum's loads (store forwarding)
    for about as long as the whole combine takes. With the mean a cell behind, the same values come ×1.2–1.3
    faster (``python -m bench.bench_coverage``). In the loops the test and the sum are written out, not
    called: passing the row view through one more call cost as much again.
    """
    if 0 <= gx < geo[_G_NX] and 0 <= gy < geo[_G_NY]:
        mean[gx, gy] = np.float32(0.5 + _weighted_sum(row, mean_w))


@njit(cache=True, nogil=True)
def _blend_combine(
    p: F32Array, q_: F32Array, r: F32Array, t: F32Array, a: np.float32, b: np.float32, f: np.float32, row: U16Array
) -> None:
    """row_k ← max(row_k, rint(65535 (G + Ğ − G Ğ))), Ğ_k as :func:`blend_rows`, G_k = row_k / 65535."""
    inv_q = np.float32(1.0 / _Q)
    qq = np.float32(_Q)
    for k in range(row.shape[0]):
        lo = a * p[k] + b * r[k]
        hi = a * q_[k] + b * t[k]
        gs = lo + (hi - lo) * f
        old = np.float32(row[k])
        og = old * inv_q
        v = np.rint((og + gs - og * gs) * qq)
        row[k] = np.uint16(v if v > old else old)


@njit(cache=True, nogil=True)
def apply_cells(
    ix: I64Array, iy: I64Array, mu: F64Array, j: int, s: float,
    flat: F32Array, offset: I64Array, rows: I64Array, step_m: F64Array,
    pool: U16Array, index: I32Array, owned: U8Array, free: I32Array,
    nfree: I64Array, mean: F32Array, mean_w: F64Array,
    geo: I64Array,
) -> int:
    """One reading (one sigma) into its cells; returns the cells updated."""
    done = 0
    prev, pgx, pgy = pool[0, 0, 0], -1, -1  # the last cell combined, whose mean is still to be set
    for i in range(ix.shape[0]):
        cx, cy = ix[i], iy[i]
        if not (geo[_G_LO0] <= cx < geo[_G_HI0] and geo[_G_LO1] <= cy < geo[_G_HI1]):
            continue
        at = table_rows(offset, rows, step_m, j, s, abs(mu[i]))
        if _gains(flat, at):
            t = geo[_G_TILE]
            tx, ty = cx // t, cy // t
            tile = _writable(tx - geo[_G_T0X], ty - geo[_G_T0Y], pool, index, owned, free, nfree)
            if 0 <= pgx < geo[_G_NX] and 0 <= pgy < geo[_G_NY]:  # the previous cell's mean (_set_mean)
                mean[pgx, pgy] = np.float32(0.5 + _weighted_sum(prev, mean_w))
            _, pr, qr, rr, tr, ca, cb, cf = at
            prev = tile[cx - tx * t, cy - ty * t]
            _blend_combine(flat[pr], flat[qr], flat[rr], flat[tr], ca, cb, cf, prev)
            pgx, pgy = cx - geo[_G_WX0], cy - geo[_G_WY0]
            done += 1
    _set_mean(mean, prev, pgx, pgy, mean_w, geo)
    return done


@njit(cache=True, nogil=True)
def _beam_line(
    east_m: float, north_m: float, yaw_rad: float, cell_m: float, reach_m: float,
    ix: I64Array, iy: I64Array, mu: F64Array,
) -> int:
    """:func:`vehicle_agent.swath.beam_line_cells` into ``ix``, ``iy``, ``mu`` (the same cells, in the order
    the line visits them, with the same operations); returns how many. The buffers must hold one cell per
    point of the line, 2 ceil(reach_m / (cell_m / 4)) + 1."""
    q = 0.25 * cell_m
    n_side = math.ceil(reach_m / q)
    ne, nn = -math.sin(yaw_rad), math.cos(yaw_rad)
    m = 0
    px, py = 0, 0
    for i in range(-n_side, n_side + 1):
        s = np.float64(i) * q
        cx = math.floor((east_m + s * ne) / cell_m)
        cy = math.floor((north_m + s * nn) / cell_m)
        if i > -n_side and cx == px and cy == py:
            continue
        px, py = cx, cy
        u = ne * ((cx + 0.5) * cell_m - east_m) + nn * ((cy + 0.5) * cell_m - north_m)
        if abs(u) <= reach_m:
            ix[m], iy[m], mu[m] = cx, cy, u
            m += 1
    return m


@njit(cache=True, nogil=True)
def sample_segment(
    e0: float, n0: float, y0: float, c0: F64Array, e1: float, n1: float, c1: F64Array,
    length: float, dyaw: float, s: float, step: float, max_range_m: float, cell_m: float,
    flat: F32Array, offset: I64Array, rows: I64Array, step_m: F64Array,
    sigma_min_m: float, log_ratio: float, n_sigma: int,
    pool: U16Array, index: I32Array, owned: U8Array, free: I32Array,
    nfree: I64Array, mean: F32Array, mean_w: F64Array, geo: I64Array,
) -> tuple[float, int, int, int]:
    """Per-sample crediting of one segment from arc length ``s`` on, a reading every ``step`` (as
    :meth:`vehicle_agent.coverage_map.CoverageMap._record_samples` with :func:`vehicle_agent.swath.beam_line_cells`
    and :func:`apply_cells` for each sample: the same operations in the same order, cell by cell).

    ``c0``, ``c1``: the end poses' (east, north) covariances as (ee, en, nn). Returns (the arc length to resume
    at, the first past ``length`` when done; cells updated; the free tiles that sample needs; the table slice
    it needs built plus one, else -1). It stops before a sample whose table slices are not built yet, or whose
    cells could touch more tiles than the pool has free.
    """
    done = 0
    t = geo[_G_TILE]
    # No sample's cross-track sigma exceeds the root of the larger trace of the two ends' covariances.
    sigma_max = math.sqrt(max(c0[0] + c0[2], c1[0] + c1[2], 0.0))
    cap = 2 * math.ceil((max_range_m + 5.0 * sigma_max + 1.0) / (0.25 * cell_m)) + 3
    ix = np.empty(cap, np.int64)
    iy = np.empty(cap, np.int64)
    mu = np.empty(cap, np.float64)
    while s < length:
        f = s / length
        yaw = y0 + f * dyaw
        sigma = cross_track_sigma_nb(
            (1.0 - f) * c0[0] + f * c1[0], (1.0 - f) * c0[1] + f * c1[1], (1.0 - f) * c0[2] + f * c1[2], yaw
        )
        reach = max_range_m + 5.0 * max(sigma, 0.0) + 1.0
        m = _beam_line(e0 + f * (e1 - e0), n0 + f * (n1 - n0), yaw, cell_m, reach, ix, iy, mu)
        if m > 0:
            j, w = slice_index(sigma, sigma_min_m, log_ratio, n_sigma)
            if offset[j + 1] < 0 or (j >= 0 and offset[j + 2] < 0):
                return s, done, 0, j + 1
            lo_x, hi_x, lo_y, hi_y = ix[0], ix[0], iy[0], iy[0]
            for i in range(1, m):
                lo_x, hi_x = min(lo_x, ix[i]), max(hi_x, ix[i])
                lo_y, hi_y = min(lo_y, iy[i]), max(hi_y, iy[i])
            tx0, tx1 = max(lo_x, geo[_G_LO0]) // t, min(hi_x, geo[_G_HI0] - 1) // t
            ty0, ty1 = max(lo_y, geo[_G_LO1]) // t, min(hi_y, geo[_G_HI1] - 1) // t
            need = max(tx1 - tx0 + 1, 0) * max(ty1 - ty0 + 1, 0)
            if nfree[0] < need:
                return s, done, need, -1
            done += apply_cells(
                ix[:m], iy[:m], mu[:m], j, w, flat, offset, rows, step_m,
                pool, index, owned, free, nfree, mean, mean_w, geo,
            )
        s += step
    return s, done, 0, -1


@njit(cache=True, nogil=True)
def _any_tile(tile_mask: U8Array, tx0: int, tx1: int, ty0: int, ty1: int) -> bool:
    for tx in range(tx0, tx1 + 1):
        for ty in range(ty0, ty1 + 1):
            if tile_mask[tx, ty]:
                return True
    return False


@njit(cache=True, nogil=True)
def restore_cells(
    mask: U8Array, tile_mask: U8Array, snap_index: I32Array, snap_mean: F32Array,
    pool: U16Array, index: I32Array, owned: U8Array, free: I32Array, nfree: I64Array,
    mean: F32Array, geo: I64Array,
) -> int:
    """Every cell set in ``mask`` back to its value in a snapshot (index, mean grid); returns the cells."""
    t = geo[_G_TILE]
    lo0, lo1 = geo[_G_LO0], geo[_G_LO1]
    done = 0
    for tx in range(index.shape[0]):
        for ty in range(index.shape[1]):
            if not tile_mask[tx, ty] or index[tx, ty] < 0:
                continue  # no dirty cell here, or no tile: the cells are at their start value in both
            tile = _writable(tx, ty, pool, index, owned, free, nfree)
            src = snap_index[tx, ty]
            ix0, iy0 = (tx + geo[_G_T0X]) * t, (ty + geo[_G_T0Y]) * t
            for lx in range(t):
                mx = ix0 + lx - lo0
                if mx < 0 or mx >= mask.shape[0]:
                    continue
                for ly in range(t):
                    my = iy0 + ly - lo1
                    if my < 0 or my >= mask.shape[1] or mask[mx, my] == 0:
                        continue
                    if src < 0:
                        tile[lx, ly] = 0
                    else:
                        tile[lx, ly] = pool[src, lx, ly]
                    gx, gy = ix0 + lx - geo[_G_WX0], iy0 + ly - geo[_G_WY0]
                    if 0 <= gx < geo[_G_NX] and 0 <= gy < geo[_G_NY]:
                        mean[gx, gy] = snap_mean[gx, gy]
                    done += 1
    return done




@njit(cache=True, nogil=True)
def _between_beams(
    ce: float, cn: float, e0: float, n0: float, a0x: float, a0y: float, e1: float, n1: float, a1x: float,
    a1y: float,
) -> float:
    """Where the cell centre (ce, cn) lies between a segment's two beam lines (through (e0, n0) and (e1, n1),
    normals (a0x, a0y) and (a1x, a1y)): the fraction u0 / (u0 − u1) along the segment when it is ahead of
    the first (u0 >= 0) and behind the second (u1 < 0), as :func:`vehicle_agent.swath.segment_cells` tests
    it; else -1."""
    u0 = a0x * (ce - e0) + a0y * (cn - n0)
    u1 = a1x * (ce - e1) + a1y * (cn - n1)
    if not (u0 >= 0.0 and u1 < 0.0):
        return -1.0
    return u0 / (u0 - u1)


@njit(cache=True, nogil=True)
def _line_range(
    o: int, by_rows: bool, e0: float, n0: float, a0x: float, a0y: float, e1: float, n1: float, a1x: float,
    a1y: float, box: tuple[int, int, int, int], cell_m: float,
) -> tuple[int, int]:
    """The cells of row ``o`` (``by_rows``) or column ``o`` of a segment's ``box`` that may lie between its
    beam lines (:func:`column_range`, with the axes swapped for a row). A beam line across a segment heading
    north spans many columns and one or two rows: row by row, that is one range a row, not one a column."""
    bx0, bx1, by0, by1 = box
    c = (o + 0.5) * cell_m
    if by_rows:
        return column_range(c, n0, e0, a0y, a0x, n1, e1, a1y, a1x, bx0, bx1, cell_m)
    return column_range(c, e0, n0, a0x, a0y, e1, n1, a1x, a1y, by0, by1, cell_m)


@njit(cache=True, nogil=True)
def _segment_box(
    e: F64Array, n: F64Array, y: F64Array, cov: F64Array, i: int, max_range_m: float, cell_m: float,
    geo: I64Array,
) -> tuple[float, float, float, float, int, int, int, int]:
    """Segment i's mean covariance (c00, c01, c11), its reach (m), and the cells of its bounding box
    (bx0, bx1, by0, by1) clipped to the stored box (empty when bx1 < bx0 or by1 < by0)."""
    lo0, lo1, hi0, hi1 = geo[_G_LO0], geo[_G_LO1], geo[_G_HI0] - 1, geo[_G_HI1] - 1
    e0, n0, y0, e1, n1, y1 = e[i], n[i], y[i], e[i + 1], n[i + 1], y[i + 1]
    c00 = 0.5 * (cov[i, 0] + cov[i + 1, 0])
    c01 = 0.5 * (cov[i, 1] + cov[i + 1, 1])
    c11 = 0.5 * (cov[i, 2] + cov[i + 1, 2])
    reach = max_range_m + 5.0 * max(cross_track_sigma_nb(c00, c01, c11, y0), 0.0) + 1.0
    bx0, bx1, by0, by1 = _reach_box(e0, n0, y0, e1, n1, y1, reach, cell_m, (lo0, hi0, lo1, hi1))
    return c00, c01, c11, reach, bx0, bx1, by0, by1


@njit(cache=True, nogil=True)
def _reach_box(
    e0: float, n0: float, y0: float, e1: float, n1: float, y1: float, reach: float, cell_m: float,
    clip: tuple[int, int, int, int],
) -> tuple[int, int, int, int]:
    """The cells (bx0, bx1, by0, by1) of the bounding box of the quadrilateral between a segment's two beam
    lines, out to ``reach`` on both sides (as :func:`vehicle_agent.swath.segment_cells`), clipped to the
    cells ``clip`` = (x lo, x hi, y lo, y hi), inclusive; empty when bx1 < bx0 or by1 < by0."""
    a0x, a0y = math.cos(y0), math.sin(y0)
    a1x, a1y = math.cos(y1), math.sin(y1)
    xa, xb, xc, xd = e0 - reach * a0y, e0 + reach * a0y, e1 - reach * a1y, e1 + reach * a1y
    ya, yb, yc, yd = n0 + reach * a0x, n0 - reach * a0x, n1 + reach * a1x, n1 - reach * a1x
    bx0 = max(math.floor(min(min(xa, xb), min(xc, xd)) / cell_m), clip[0])
    bx1 = min(math.floor(max(max(xa, xb), max(xc, xd)) / cell_m), clip[1])
    by0 = max(math.floor(min(min(ya, yb), min(yc, yd)) / cell_m), clip[2])
    by1 = min(math.floor(max(max(ya, yb), max(yc, yd)) / cell_m), clip[3])
    return bx0, bx1, by0, by1


@njit(cache=True, nogil=True)
def _sweep_segment(
    e: F64Array, n: F64Array, y: F64Array, i: int, reach: float, box: tuple[int, int, int, int], cell_m: float,
    flat: F32Array, blend: tuple[int, int, int, int, float, np.float32, np.float32],
    pool: U16Array, index: I32Array, owned: U8Array, free: I32Array,
    nfree: I64Array, mean: F32Array, mean_w: F64Array,
    geo: I64Array, mode: int, mask: U8Array, tile_mask: U8Array,
) -> int:
    """Segment i's swath cells (as :func:`vehicle_agent.swath.segment_cells`) line by line (:func:`_line_range`):
    combined into the tiles, or marked (``mode``, see :func:`sweep`). Returns the cells updated or marked."""
    done = 0
    t = geo[_G_TILE]
    lo0, lo1 = geo[_G_LO0], geo[_G_LO1]
    t0x, t0y, wx0, wy0 = geo[_G_T0X], geo[_G_T0Y], geo[_G_WX0], geo[_G_WY0]
    bx0, bx1, by0, by1 = box
    e0, n0, y0, e1, n1, y1 = e[i], n[i], y[i], e[i + 1], n[i + 1], y[i + 1]
    dyaw = (y1 - y0 + math.pi) % (2.0 * math.pi) - math.pi
    a0x, a0y = math.cos(y0), math.sin(y0)
    a1x, a1y = math.cos(y1), math.sin(y1)
    tile = pool[0]  # the tile of the last cell written, while the next ones stay in it
    tile_x, tile_y = -1, -1
    prev, pgx, pgy = pool[0, 0, 0], -1, -1  # the last cell combined, whose mean is still to be set
    de, dn = e1 - e0, n1 - n0
    # On a straight segment yaw = y0 + f * 0 is y0 exactly: its sine and cosine once, not per cell.
    straight = dyaw == 0.0
    sy0, cy0 = math.sin(y0), math.cos(y0)
    # Line by line across the box's longer side (_line_range); no cell is swept twice by one segment, so the
    # order changes nothing the map holds.
    by_rows = bx1 - bx0 > by1 - by0
    o_lo, o_hi = (by0, by1) if by_rows else (bx0, bx1)
    for o in range(o_lo, o_hi + 1):
        r0, r1 = _line_range(o, by_rows, e0, n0, a0x, a0y, e1, n1, a1x, a1y, box, cell_m)
        if r1 < r0:
            continue
        to = o // t  # the line's tile and place in it, and the running ones along it
        lo_ = o - to * t
        ti = r0 // t
        li = r0 - ti * t - 1
        for r in range(r0, r1 + 1):
            li += 1
            if li == t:
                li = 0
                ti += 1
            # (cell x, y; in its tile x, y; tile x, y in the index)
            cx, cy, lx, ly, tx, ty = (r, o, li, lo_, ti - t0x, to - t0y) if by_rows else (o, r, lo_, li, to - t0x, ti - t0y)
            gx = cx - wx0
            ce = (cx + 0.5) * cell_m
            cn = (cy + 0.5) * cell_m
            f = _between_beams(ce, cn, e0, n0, a0x, a0y, e1, n1, a1x, a1y)
            if f < 0.0:
                continue
            if straight:
                sy, cy_ = sy0, cy0
            else:
                yaw = y0 + f * dyaw
                sy, cy_ = math.sin(yaw), math.cos(yaw)
            mu = -sy * (ce - (e0 + f * de)) + cy_ * (cn - (n0 + f * dn))
            if abs(mu) > reach:
                continue
            if mode == _SWEEP_MARK:
                mask[cx - lo0, cy - lo1] = 1
                tile_mask[tx, ty] = 1
                done += 1
                continue
            if mode == _SWEEP_MASKED and mask[cx - lo0, cy - lo1] == 0:
                continue
            at = table_at(blend, abs(mu))
            if not _gains(flat, at):
                continue
            if tx != tile_x or ty != tile_y:
                tile = _writable(tx, ty, pool, index, owned, free, nfree)
                tile_x, tile_y = tx, ty
            if 0 <= pgx < geo[_G_NX] and 0 <= pgy < geo[_G_NY]:  # the previous cell's mean (_set_mean)
                mean[pgx, pgy] = np.float32(0.5 + _weighted_sum(prev, mean_w))
            _, pr, qr, rr, tr, ca, cb, cf = at
            prev = tile[lx, ly]
            _blend_combine(flat[pr], flat[qr], flat[rr], flat[tr], ca, cb, cf, prev)
            pgx, pgy = gx, cy - wy0
            done += 1
    _set_mean(mean, prev, pgx, pgy, mean_w, geo)
    return done


@njit(cache=True, nogil=True)
def sweep(
    e: F64Array, n: F64Array, y: F64Array,
    cov: F64Array, rec: npt.NDArray[np.bool_], start: int, max_range_m: float, cell_m: float,
    flat: F32Array, offset: I64Array, rows: I64Array, step_m: F64Array,
    sigma_min_m: float, log_ratio: float, n_sigma: int,
    pool: U16Array, index: I32Array, owned: U8Array, free: I32Array,
    nfree: I64Array, mean: F32Array, mean_w: F64Array,
    geo: I64Array, mode: int, mask: U8Array, tile_mask: U8Array,
) -> tuple[int, int, int, int]:
    """Per-pass crediting of segments ``start..`` (as :func:`vehicle_agent.swath.segment_cells` + apply).

    ``mode``: ``SWEEP_ALL`` applies every cell; ``SWEEP_MASKED`` only the cells set in ``mask`` (over the
    stored box), skipping segments with no cell in a tile set in ``tile_mask``; ``SWEEP_MARK`` applies
    nothing and sets the swept cells in ``mask`` and their tiles in ``tile_mask``.

    Returns (the segment to resume at, else -1; cells updated or marked; the free tiles that segment needs;
    the table slice it needs built plus one, else -1). The kernel stops before a segment whose blend needs
    a slice not built yet, or that could touch more tiles than the pool has free.
    """
    done = 0
    t = geo[_G_TILE]
    t0x, t0y = geo[_G_T0X], geo[_G_T0Y]
    for i in range(start, rec.shape[0]):
        if not rec[i]:
            continue
        c00, c01, c11, reach, bx0, bx1, by0, by1 = _segment_box(e, n, y, cov, i, max_range_m, cell_m, geo)
        if bx1 < bx0 or by1 < by0:
            continue
        if mode == _SWEEP_MASKED and not _any_tile(tile_mask, bx0 // t - t0x, bx1 // t - t0x, by0 // t - t0y, by1 // t - t0y):
            continue
        need = 0 if mode == _SWEEP_MARK else (bx1 // t - bx0 // t + 1) * (by1 // t - by0 // t + 1)
        dyaw = (y[i + 1] - y[i] + math.pi) % (2.0 * math.pi) - math.pi
        j, s = slice_index(cross_track_sigma_nb(c00, c01, c11, y[i] + 0.5 * dyaw), sigma_min_m, log_ratio, n_sigma)
        if mode != _SWEEP_MARK and (offset[j + 1] < 0 or (j >= 0 and offset[j + 2] < 0)):
            return i, done, need, j + 1
        if nfree[0] < need:
            return i, done, need, -1
        blend = table_blend(offset, rows, step_m, -1 if mode == _SWEEP_MARK else j, s)  # marking reads no table
        done += _sweep_segment(
            e, n, y, i, reach, (bx0, bx1, by0, by1), cell_m, flat, blend, pool, index, owned, free, nfree,
            mean, mean_w, geo, mode, mask, tile_mask,
        )
    return -1, done, 0, -1


@njit(cache=True, nogil=True)
def _interp_right(x: float, xp: F64Array, fp: F64Array, right: float) -> float:
    """``np.interp(x, xp, fp, right=right)`` for one x >= xp[0], with NumPy's operations: the interval by
    bisection, ``slope * (x - xp[j]) + fp[j]``, a knot's own value at the knot."""
    last = xp.shape[0] - 1
    if x > xp[last]:
        return right
    if x == xp[last]:
        return fp[last]
    lo, hi = 0, last  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if x == xp[lo]:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    v = slope * (x - xp[lo]) + fp[lo]
    if math.isnan(v):
        v = slope * (x - xp[lo + 1]) + fp[lo + 1]
        if math.isnan(v) and fp[lo] == fp[lo + 1]:
            v = fp[lo]
    return v


@njit(cache=True, nogil=True)
def truth_segment(
    e0: float, n0: float, y0: float, e1: float, n1: float, y1: float, reach_m: float, cell_m: float,
    ix0: int, iy0: int, curve_y: F64Array, curve_c: F64Array, conf: F32Array,
) -> int:
    """The true confidence grid ``conf`` (nx, ny), whose cell (0, 0) is map cell (ix0, iy0), after the sonar
    recorded between two true poses: each swept cell's value raised to P(|mu|) of the curve (``curve_y``,
    ``curve_c``; 0.5 beyond its last knot). The cells and their mu are those of
    :func:`vehicle_agent.swath.segment_cells` with ``reach_m`` (no sigma), with the same operations; returns
    how many cells in the grid were swept."""
    nx, ny = conf.shape
    dyaw = (y1 - y0 + math.pi) % (2.0 * math.pi) - math.pi
    a0x, a0y = math.cos(y0), math.sin(y0)
    a1x, a1y = math.cos(y1), math.sin(y1)
    bx0, bx1, by0, by1 = _reach_box(e0, n0, y0, e1, n1, y1, reach_m, cell_m, (ix0, ix0 + nx - 1, iy0, iy0 + ny - 1))
    done = 0
    for cx in range(bx0, bx1 + 1):
        ce = (cx + 0.5) * cell_m
        for cy in range(by0, by1 + 1):
            cn = (cy + 0.5) * cell_m
            f = _between_beams(ce, cn, e0, n0, a0x, a0y, e1, n1, a1x, a1y)
            if f < 0.0:
                continue
            yaw = y0 + f * dyaw
            mu = -math.sin(yaw) * (ce - (e0 + f * (e1 - e0))) + math.cos(yaw) * (cn - (n0 + f * (n1 - n0)))
            if abs(mu) > reach_m:
                continue
            v = np.float32(_interp_right(abs(mu), curve_y, curve_c, 0.5))
            if v > conf[cx - ix0, cy - iy0]:
                conf[cx - ix0, cy - iy0] = v
            done += 1
    return done
