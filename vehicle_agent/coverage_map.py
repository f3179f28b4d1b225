"""The probabilistic coverage map: per cell, the distribution of its coverage level W.

Each cell holds G_k = P(W >= w_k) on the discrete confidence levels (W = 0.5 everywhere at the start). A
reading with P(W̆ >= w_k) = Ğ_k combines by MAX: the CDFs multiply, so
G_k ← 1 − (1 − G_k)(1 − Ğ_k), which never lowers G (paper, eq. 33).

Storage: square tiles of ``tile_cells`` × ``tile_cells`` cells × K' levels of uint16 (G scaled by 65535),
allocated on first touch from one pool (reserved for every tile of the box: zero pages the system commits
only when a tile is first written, so a map holds the memory of the tiles it touched); cells outside the workspace's bounding box (plus a
margin) are not stored, nor are the levels above the sensor curve's maximum (no reading can raise them,
:attr:`SingleReadingModel.stored_levels`). Alongside, a dense float32 grid over the workspace box keeps each
cell's mean confidence, so metrics and pictures never decode all levels; P(W >= w_th) is one stored level,
gathered from the tiles when asked for. Snapshots (for the sliding window) share tiles copy-on-write: taking one costs
O(number of tiles), and a tile is copied only when next written.

Crediting: ``per-pass`` (default) applies each swept segment once (cells tile the track without overlap,
see :mod:`vehicle_agent.swath`), so a cell is credited once per pass. ``per-sample`` steps along the track
every ``sample_step_m`` and updates the cells on the beam line at each step, as the authors' code did.

Speed: the work is done by compiled kernels (numba, :mod:`vehicle_agent.coverage_kernels`) that sweep a
whole run of segments at once, look the readings up in the flat Lemma 1 tables and combine them into the
tiles in place, cell by cell in segment order, so a run gives exactly what applying its segments one at a
time does (``tests/unit/vehicle_agent/test_coverage_engine.py`` holds the per-segment reference).
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from fleet.config import CoverageConfig
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.coverage_kernels import (
    G_T0X,
    G_T0Y,
    SWEEP_ALL,
    SWEEP_MARK,
    SWEEP_MASKED,
    Q,
    apply_cells,
    gather_level,
    restore_cells,
    sample_segment,
    sweep,
)
from vehicle_agent.reading_model import ConfidenceLevels, KernelTables, SingleReadingModel, slice_index
from vehicle_agent.swath import CellReadings
from vehicle_agent.workspace import Workspace

__all__ = ["CellMask", "CoverageMap", "CoverageMetrics", "MapSnapshot", "TrackArrays", "TrackLike"]

_Q = Q
F32Array = npt.NDArray[np.float32]
U16Array = npt.NDArray[np.uint16]
I32Array = npt.NDArray[np.int32]



@dataclass(frozen=True, slots=True)
class CoverageMetrics:
    """Completion figures over the workspace's cells.

    Attributes:
        fraction_covered: fraction of cells with P(W >= w_th) >= P2.
        mean_confidence: grid mean of each cell's mean confidence (the paper's Table 1 figure).
        cells: number of cells in the workspace.
        complete: the config's completion test (``CoverageConfig.is_complete``: fraction_covered > P1 by
            default; mean_confidence >= completion_value in paper mode).
    """

    fraction_covered: float
    mean_confidence: float
    cells: int
    complete: bool

    def as_dict(self) -> dict[str, float | int | bool]:
        return {
            "fraction_covered": self.fraction_covered,
            "mean_confidence": self.mean_confidence,
            "cells": self.cells,
            "complete": self.complete,
        }


@dataclass(frozen=True, eq=False)
class MapSnapshot:
    """A restorable state of a :class:`CoverageMap` (tiles shared copy-on-write).

    Attributes:
        index: (tiles x, tiles y) pool slot of each tile, -1 where none.
        mean: (nx, ny) mean confidence.
        carry_m: per-sample crediting's arc length since the last sample.
        updates: cell-updates applied when the snapshot was taken.
    """

    index: I32Array
    mean: F32Array
    carry_m: float
    updates: int


class TrackLike(Protocol):
    """A run of pose beliefs as arrays (:class:`TrackArrays`, :class:`vehicle_agent.smoother.WindowTrack`)."""

    @property
    def east_m(self) -> npt.NDArray[np.float64]: ...
    @property
    def north_m(self) -> npt.NDArray[np.float64]: ...
    @property
    def yaw_rad(self) -> npt.NDArray[np.float64]: ...
    @property
    def cov_en_m2(self) -> npt.NDArray[np.float64]: ...
    def __len__(self) -> int: ...


@dataclass(frozen=True, slots=True)
class TrackArrays:
    """A run of poses as arrays, for :meth:`CoverageMap.record_track`.

    Attributes:
        east_m, north_m, yaw_rad: (m,) mean poses, local frame, yaw counter-clockwise from east.
        cov_en_m2: (m, 3) position covariance (east-east, east-north, north-north), local frame.
    """

    east_m: npt.NDArray[np.float64]
    north_m: npt.NDArray[np.float64]
    yaw_rad: npt.NDArray[np.float64]
    cov_en_m2: npt.NDArray[np.float64]

    @classmethod
    def from_beliefs(cls, beliefs: Sequence[PoseBelief]) -> TrackArrays:
        m = len(beliefs)
        e, n, y = np.empty(m), np.empty(m), np.empty(m)
        cov = np.empty((m, 3))
        for i, b in enumerate(beliefs):
            e[i], n[i], y[i] = b.east_m, b.north_m, b.yaw_rad
            c = b.cov_en_m2
            cov[i, 0], cov[i, 1], cov[i, 2] = c[0, 0], c[0, 1], c[1, 1]
        return cls(e, n, y, cov)

    def __len__(self) -> int:
        return int(self.east_m.shape[0])


@dataclass(frozen=True, slots=True)
class CellMask:
    """A set of a map's stored cells (:meth:`CoverageMap.cell_mask`).

    Attributes:
        cells: (stored box x, stored box y) 1 where the cell is in the set.
        tiles: (tiles x, tiles y) 1 where a tile holds a cell of the set.
    """

    cells: npt.NDArray[np.uint8]
    tiles: npt.NDArray[np.uint8]

    def count(self) -> int:
        return int(np.count_nonzero(self.cells))


class CoverageMap:
    """A tiled probabilistic coverage map over one workspace.

    Not thread-safe: owned by the vehicle's estimator thread.
    """

    def __init__(
        self, model: SingleReadingModel, workspace: Workspace, cfg: CoverageConfig, *, margin_m: float = 0.0
    ) -> None:
        if abs(workspace.cell_m - cfg.cell_m) > 1e-12:
            raise ValueError("workspace and coverage config disagree on the cell size")
        self.model = model
        self.workspace = workspace
        self.cfg = cfg
        self.levels = model.levels
        self.tile = cfg.tile_cells
        self._kp = model.stored_levels
        nx, ny = workspace.shape
        pad = math.ceil(margin_m / cfg.cell_m)
        self._lo = (workspace.ix0 - pad, workspace.iy0 - pad)
        self._hi = (workspace.ix0 + nx + pad, workspace.iy0 + ny + pad)
        t = self.tile
        t0x, t0y = self._lo[0] // t, self._lo[1] // t
        ntx, nty = (self._hi[0] - 1) // t - t0x + 1, (self._hi[1] - 1) // t - t0y + 1
        self._geo = np.array(
            [*self._lo, *self._hi, t0x, t0y, workspace.ix0, workspace.iy0, nx, ny, t, self.levels.th_index],
            dtype=np.int64,
        )
        self._index: I32Array = np.full((ntx, nty), -1, dtype=np.int32)
        # Room for every tile of the box once; copies a snapshot keeps of tiles rewritten since grow the pool
        # (by half, rarely: a window rewrites a few tiles).
        cap = ntx * nty + 8
        self._pool: U16Array = np.zeros((cap, t, t, self._kp), dtype=np.uint16)
        self._owned = np.zeros(cap, dtype=np.uint8)
        self._free = np.arange(cap - 1, -1, -1, dtype=np.int32)  # a stack: the lowest slots on top
        self._nfree = np.array([cap], dtype=np.int64)
        self._snapshots: weakref.WeakSet[MapSnapshot] = weakref.WeakSet()
        self._mean: F32Array = np.full((nx, ny), 0.5, dtype=np.float32)
        self._mean_w = np.ascontiguousarray(self.levels.mean_weights[: self._kp], dtype=np.float64)
        # Covered: P(W >= w_th) >= P2, read on the quantised value exactly as on its float32 image.
        q = np.arange(65536, dtype=np.float64)
        first = int(np.searchsorted((q * (1.0 / _Q)).astype(np.float32) >= np.float32(cfg.p2 - 0.5 / _Q), True))
        self._covered_q: int | None = first if first <= 65535 else None
        self._no_mask = CellMask(np.zeros((1, 1), dtype=np.uint8), np.zeros((1, 1), dtype=np.uint8))
        self._carry_m = cfg.sample_step_m
        self.updates = 0  # cell-updates applied, for benchmarks


    # ------------------------------------------------------------------------------------ readings

    def record_segment(self, b0: PoseBelief, b1: PoseBelief) -> int:
        """Apply the sonar data recorded between two consecutive poses; returns cell-updates made."""
        if self.cfg.pass_credit == "per-pass":
            return self.record_track(TrackArrays.from_beliefs((b0, b1)))
        return self._record_samples(b0, b1)

    def record_segments(self, beliefs: Sequence[PoseBelief]) -> int:
        """Apply the segments between consecutive ``beliefs`` (one run, no pass end inside), in order."""
        if len(beliefs) < 2:
            return 0
        if self.cfg.pass_credit == "per-pass":
            return self.record_track(TrackArrays.from_beliefs(beliefs))
        return sum(self._record_samples(a, b) for a, b in itertools.pairwise(beliefs))

    def record_track(
        self, track: TrackLike, recorded: npt.NDArray[np.bool_] | None = None, *, only: CellMask | None = None
    ) -> int:
        """Per-pass crediting of the segments (i, i + 1) of ``track`` where ``recorded[i]`` (default all).

        The same result as :meth:`record_segment` on each recorded segment in order, in one compiled sweep;
        with ``only``, applied to the cells it holds and no others.
        """
        if only is None:
            return self._sweep_track(track, recorded, SWEEP_ALL, self._no_mask)
        return self._sweep_track(track, recorded, SWEEP_MASKED, only)

    def mark_track(self, track: TrackLike, recorded: npt.NDArray[np.bool_] | None, into: CellMask) -> int:
        """Add the cells the recorded segments of ``track`` sweep (per-pass) to ``into``; returns how many."""
        return self._sweep_track(track, recorded, SWEEP_MARK, into)

    def cell_mask(self) -> CellMask:
        """An empty set of this map's stored cells."""
        return CellMask(
            np.zeros((self._hi[0] - self._lo[0], self._hi[1] - self._lo[1]), dtype=np.uint8),
            np.zeros(self._index.shape, dtype=np.uint8),
        )

    def restore_cells(self, snap: MapSnapshot, cells: CellMask) -> int:
        """Return the cells in ``cells`` (only those) to their state in ``snap``; returns how many."""
        self._reserve(int(np.count_nonzero(cells.tiles)))
        return int(restore_cells(
            cells.cells, cells.tiles, snap.index, snap.mean, self._pool, self._index, self._owned,
            self._free, self._nfree, self._mean, self._geo,
        ))

    def _sweep_track(
        self, track: TrackLike, recorded: npt.NDArray[np.bool_] | None, mode: int, mask: CellMask
    ) -> int:
        if self.cfg.pass_credit != "per-pass":
            raise ValueError("record_track is per-pass crediting; per-sample steps along the track")
        m = len(track)
        if m < 2:
            return 0
        rec = np.ones(m - 1, dtype=np.bool_) if recorded is None else np.ascontiguousarray(recorded, dtype=np.bool_)
        e, n, y = (np.ascontiguousarray(a, dtype=np.float64) for a in (track.east_m, track.north_m, track.yaw_rad))
        cov = np.ascontiguousarray(track.cov_en_m2, dtype=np.float64)
        tabs = self.model.kernel_tables()
        done, start = 0, 0
        while True:
            start, got, need, slice_code = sweep(
                e, n, y, cov, rec, start, self.model.max_range_m, self.cfg.cell_m,
                tabs.flat, tabs.offset, tabs.rows, tabs.step_m, tabs.sigma_min_m, tabs.log_ratio, tabs.n_sigma,
                self._pool, self._index, self._owned, self._free, self._nfree,
                self._mean, self._mean_w, self._geo, mode, mask.cells, mask.tiles,
            )
            done += got
            if start < 0:
                break
            # The kernel stopped before a segment whose table slices are not built yet, or that needs more
            # free tiles than the pool has.
            if slice_code >= 0:
                tabs = self.model.kernel_tables([slice_code - 1])
            self._reserve(need)
        if mode == SWEEP_MARK:
            return done
        self.updates += done
        return done

    def end_pass(self) -> None:
        """The sonar stopped recording (end of a straight track): the next pass starts afresh."""
        self._carry_m = self.cfg.sample_step_m

    def _record_samples(self, b0: PoseBelief, b1: PoseBelief) -> int:
        """Per-sample crediting of one segment: a beam-line reading every ``sample_step_m`` of arc length,
        carried over from the segment before (:func:`vehicle_agent.coverage_kernels.sample_segment`)."""
        step = self.cfg.sample_step_m
        length = math.hypot(b1.east_m - b0.east_m, b1.north_m - b0.north_m)
        s = step - self._carry_m  # arc length of the first step in this segment
        done = 0
        if length <= 0.0:
            return 0
        dyaw = wrap_angle(b1.yaw_rad - b0.yaw_rad)
        c0 = np.array([b0.cov_en_m2[0, 0], b0.cov_en_m2[0, 1], b0.cov_en_m2[1, 1]], dtype=np.float64)
        c1 = np.array([b1.cov_en_m2[0, 0], b1.cov_en_m2[0, 1], b1.cov_en_m2[1, 1]], dtype=np.float64)
        tabs = self.model.kernel_tables()
        while True:
            s, got, need, slice_code = sample_segment(
                b0.east_m, b0.north_m, b0.yaw_rad, c0, b1.east_m, b1.north_m, c1, length, dyaw, s, step,
                self.model.max_range_m, self.cfg.cell_m,
                tabs.flat, tabs.offset, tabs.rows, tabs.step_m, tabs.sigma_min_m, tabs.log_ratio, tabs.n_sigma,
                self._pool, self._index, self._owned, self._free, self._nfree, self._mean, self._mean_w, self._geo,
            )
            done += got
            if s >= length:
                break
            # The kernel stopped before a sample whose table slices are not built yet, or whose cells need
            # more free tiles than the pool has.
            if slice_code >= 0:
                tabs = self.model.kernel_tables([slice_code - 1])
            self._reserve(need)
        self.updates += done
        self._carry_m = length - (s - step)
        return done

    def apply(self, readings: CellReadings) -> int:
        """Combine one reading into its cells by MAX; returns the number of cells updated."""
        if readings.size == 0:
            return 0
        ix = np.ascontiguousarray(readings.ix, dtype=np.int64)
        iy = np.ascontiguousarray(readings.iy, dtype=np.int64)
        mu = np.ascontiguousarray(readings.mu_y_m, dtype=np.float64)
        tabs = self.model.kernel_tables()
        j, s = slice_index(float(readings.sigma_y_m), tabs.sigma_min_m, tabs.log_ratio, tabs.n_sigma)
        if offset_missing(tabs, j):
            tabs = self.model.kernel_tables([j])
        t = self.tile
        tx0, tx1 = max(int(ix.min()), self._lo[0]) // t, min(int(ix.max()), self._hi[0] - 1) // t
        ty0, ty1 = max(int(iy.min()), self._lo[1]) // t, min(int(iy.max()), self._hi[1] - 1) // t
        self._reserve(max(tx1 - tx0 + 1, 0) * max(ty1 - ty0 + 1, 0))
        done = int(apply_cells(
            ix, iy, mu, j, s, tabs.flat, tabs.offset, tabs.rows, tabs.step_m,
            self._pool, self._index, self._owned, self._free, self._nfree,
            self._mean, self._mean_w, self._geo,
        ))
        self.updates += done
        return done

    # ------------------------------------------------------------------------------------ tile pool

    def _reserve(self, count: int) -> None:
        """At least ``count`` free pool slots: free the slots no map or snapshot refers to, else grow."""
        if int(self._nfree[0]) >= count:
            return
        self._collect()
        if int(self._nfree[0]) >= count:
            return
        old = self._pool.shape[0]
        cap = max(old + count, old + old // 2)
        pool = np.zeros((cap, *self._pool.shape[1:]), dtype=np.uint16)
        pool[:old] = self._pool
        self._pool = pool
        self._owned = np.concatenate((self._owned, np.zeros(cap - old, dtype=np.uint8)))
        nf = int(self._nfree[0])
        free = np.empty(cap, dtype=np.int32)
        free[: cap - old] = np.arange(cap - 1, old - 1, -1, dtype=np.int32)
        free[cap - old : cap - old + nf] = self._free[:nf]
        self._free = free
        self._nfree[0] = nf + cap - old

    def _collect(self) -> None:
        used = np.zeros(self._owned.size, dtype=np.bool_)
        for idx in [self._index, *(snap.index for snap in self._snapshots)]:
            used[idx[idx >= 0]] = True
        free = np.flatnonzero(~used).astype(np.int32)[::-1]  # the lowest slots on top
        self._free = np.zeros(self._owned.size, dtype=np.int32)
        self._free[: free.size] = free
        self._nfree[0] = free.size

    def _tile(self, slot: int) -> U16Array:
        tile: U16Array = self._pool[slot]
        return tile

    # ------------------------------------------------------------------------------------ state

    def snapshot(self) -> MapSnapshot:
        """The current state; later writes copy the tiles they touch."""
        self._owned[:] = 0
        snap = MapSnapshot(self._index.copy(), self._mean.copy(), self._carry_m, self.updates)
        self._snapshots.add(snap)
        return snap

    def restore(self, snap: MapSnapshot) -> None:
        """Return to a snapshot (which stays valid and can be restored again)."""
        self._owned[:] = 0
        self._index = snap.index.copy()
        self._mean = snap.mean.copy()
        self._carry_m = snap.carry_m

    # ------------------------------------------------------------------------------------ queries

    def distribution(self, ix: int, iy: int) -> npt.NDArray[np.float64]:
        """(K,) P(W >= w_k) of one cell."""
        out = np.zeros(self.levels.count)
        t = self.tile
        if not (self._lo[0] <= ix < self._hi[0] and self._lo[1] <= iy < self._hi[1]):
            return out
        slot = int(self._index[ix // t - self._geo[G_T0X], iy // t - self._geo[G_T0Y]])
        if slot < 0:
            return out
        out[: self._kp] = self._tile(slot)[ix % t, iy % t].astype(np.float64) / _Q
        return out

    def _p_th_q(self) -> U16Array:
        """(nx, ny) P(W >= w_th) scaled by 65535, gathered from the tiles."""
        out = np.zeros(self.workspace.shape, dtype=np.uint16)
        if self.levels.th_index < self._kp:
            gather_level(self._pool, self._index, self._geo, self.levels.th_index, out)
        return out

    @property
    def prob_covered_grid(self) -> F32Array:
        """(nx, ny) P(W >= w_th) over the workspace box (read-only float32)."""
        v: F32Array = (self._p_th_q().astype(np.float64) * (1.0 / _Q)).astype(np.float32)
        v.flags.writeable = False
        return v

    @property
    def mean_confidence_grid(self) -> F32Array:
        """(nx, ny) mean confidence over the workspace box (read-only view)."""
        v = self._mean.view()
        v.flags.writeable = False
        return v

    def covered_grid(self) -> npt.NDArray[np.bool_]:
        """(nx, ny) True where P(W >= w_th) >= P2."""
        if self._covered_q is None:
            return np.zeros(self.workspace.shape, dtype=np.bool_)
        return self._p_th_q() >= np.uint16(self._covered_q)

    def metrics(self) -> CoverageMetrics:
        mask = self.workspace.mask
        n = int(mask.sum())
        frac = float(self.covered_grid()[mask].mean()) if n else 0.0
        mean = float(self._mean[mask].astype(np.float64).mean()) if n else 0.5
        return CoverageMetrics(frac, mean, n, self.cfg.is_complete(frac, mean))

    @property
    def tile_count(self) -> int:
        return int(np.count_nonzero(self._index >= 0))

    def memory_bytes(self) -> int:
        """Bytes held by the map's tiles and dense grids (tiles shared with snapshots counted once here)."""
        per_tile = self.tile * self.tile * self._kp * 2
        return per_tile * self.tile_count + self._mean.nbytes

    def pool_bytes(self) -> int:
        """Bytes of the pool's slots the map or a live snapshot holds (the memory the tiles commit)."""
        used = np.zeros(self._owned.size, dtype=np.bool_)
        for idx in [self._index, *(snap.index for snap in self._snapshots)]:
            used[idx[idx >= 0]] = True
        return int(np.count_nonzero(used)) * int(self._pool[0].nbytes)


# ---------------------------------------------------------------------------------------- helpers

def offset_missing(tabs: KernelTables, j: int) -> bool:
    """Whether blend j (:func:`slice_index`) reads a slice ``tabs`` lacks."""
    return bool(tabs.offset[j + 1] < 0 or (j >= 0 and tabs.offset[j + 2] < 0))


def _load_kernels() -> None:
    """Run each kernel once on a small map, so that a process loads the compiled code (and numba's
    compiler its runtime, about a second) when it imports this module, not at its first keyframe: a vehicle
    agent that starts late against a fast simulator would fall behind."""
    from vehicle_agent.sensor_curve import SensorCurve

    curve = SensorCurve(y_m=np.array([0.0, 2.0, 6.0]), confidence=np.array([0.9, 0.99, 0.5]), name="load")
    model = SingleReadingModel(curve, ConfidenceLevels(16, 0.95))
    ws = Workspace.from_polygon(((0.0, 0.0), (16.0, 0.0), (16.0, 16.0), (0.0, 16.0)), 1.0)
    cmap = CoverageMap(model, ws, CoverageConfig(levels=16, tile_cells=8))
    track = TrackArrays(np.array([8.0, 8.0]), np.array([6.0, 7.0]), np.full(2, math.pi / 2), np.tile([0.3, 0.0, 0.3], (2, 1)))
    snap = cmap.snapshot()
    cmap.record_track(track)
    cells = cmap.cell_mask()
    cmap.mark_track(track, None, cells)
    cmap.restore_cells(snap, cells)
    cmap.record_track(track, only=cells)
    cmap.apply(CellReadings(np.array([8]), np.array([8]), np.array([1.0]), 0.3))
    cov = np.eye(2) * 0.3
    CoverageMap(model, ws, CoverageConfig(levels=16, tile_cells=8, pass_credit="per-sample")).record_segment(
        PoseBelief(0.0, 8.0, 6.0, math.pi / 2, cov), PoseBelief(1.0, 8.0, 7.0, math.pi / 2, cov)
    )
    cmap.metrics()


_load_kernels()
