"""The probabilistic coverage map: per cell, the distribution of its coverage level W.

Each cell holds G_k = P(W >= w_k) on the discrete confidence levels (W = 0.5 everywhere at the start). A
reading with P(W̆ >= w_k) = Ğ_k combines by MAX: the CDFs multiply, so
G_k ← 1 − (1 − G_k)(1 − Ğ_k), which never lowers G (paper, eq. 33).

Storage: square tiles of ``tile_cells`` × ``tile_cells`` cells × K levels of uint16 (G scaled by 65535),
allocated on first touch; cells outside the workspace's bounding box (plus a margin) are not stored.
Alongside, dense float32 grids over the workspace box keep each cell's P(W >= w_th) and mean confidence,
so metrics, pictures and the planner never decode tiles. Snapshots (for the sliding window) share tiles
copy-on-write: taking one costs O(number of tiles), and a tile is copied only when next written.

Crediting: ``per-pass`` (default) applies each swept segment once (cells tile the track without overlap,
see :mod:`vehicle_agent.swath`), so a cell is credited once per pass. ``per-sample`` steps along the track
every ``sample_step_m`` and updates the cells on the beam line at each step, as the authors' code did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleet.config import CoverageConfig
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.swath import CellReadings, beam_line_cells, cross_track_sigma, segment_cells
from vehicle_agent.workspace import Workspace

__all__ = ["CoverageMap", "CoverageMetrics", "MapSnapshot"]

_Q = 65535.0
F32Array = npt.NDArray[np.float32]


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


@dataclass(frozen=True)
class MapSnapshot:
    """A restorable state of a :class:`CoverageMap` (tiles shared copy-on-write)."""

    tiles: dict[tuple[int, int], npt.NDArray[np.uint16]]
    p_th: F32Array
    mean: F32Array
    carry_m: float
    updates: int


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
        nx, ny = workspace.shape
        pad = math.ceil(margin_m / cfg.cell_m)
        self._lo = (workspace.ix0 - pad, workspace.iy0 - pad)
        self._hi = (workspace.ix0 + nx + pad, workspace.iy0 + ny + pad)
        self._tiles: dict[tuple[int, int], npt.NDArray[np.uint16]] = {}
        self._owned: set[tuple[int, int]] = set()
        self._p_th: F32Array = np.zeros((nx, ny), dtype=np.float32)
        self._mean: F32Array = np.full((nx, ny), 0.5, dtype=np.float32)
        self._carry_m = cfg.sample_step_m
        self.updates = 0  # cell-updates applied, for benchmarks

    # ------------------------------------------------------------------------------------ readings

    def record_segment(self, b0: PoseBelief, b1: PoseBelief) -> int:
        """Apply the sonar data recorded between two consecutive poses; returns cell-updates made."""
        if self.cfg.pass_credit == "per-pass":
            sigma = cross_track_sigma(0.5 * (b0.cov_en_m2 + b1.cov_en_m2), b0.yaw_rad)
            cells = segment_cells(b0, b1, cell_m=self.cfg.cell_m, reach_m=self.model.reach_m(sigma))
            return self.apply(cells)
        return self._record_samples(b0, b1)

    def end_pass(self) -> None:
        """The sonar stopped recording (end of a straight track): the next pass starts afresh."""
        self._carry_m = self.cfg.sample_step_m

    def _record_samples(self, b0: PoseBelief, b1: PoseBelief) -> int:
        step = self.cfg.sample_step_m
        length = math.hypot(b1.east_m - b0.east_m, b1.north_m - b0.north_m)
        s = step - self._carry_m  # arc length of the first step in this segment
        done = 0
        if length <= 0.0:
            return 0
        dyaw = wrap_angle(b1.yaw_rad - b0.yaw_rad)
        while s < length:
            f = s / length
            yaw = b0.yaw_rad + f * dyaw
            cov = (1.0 - f) * b0.cov_en_m2 + f * b1.cov_en_m2
            sigma = cross_track_sigma(cov, yaw)
            cells = beam_line_cells(
                b0.east_m + f * (b1.east_m - b0.east_m),
                b0.north_m + f * (b1.north_m - b0.north_m),
                yaw,
                sigma,
                cell_m=self.cfg.cell_m,
                reach_m=self.model.reach_m(sigma),
            )
            done += self.apply(cells)
            s += step
        self._carry_m = length - (s - step)
        return done

    def apply(self, readings: CellReadings) -> int:
        """Combine one reading into its cells by MAX; returns the number of cells updated."""
        ix, iy = readings.ix, readings.iy
        inb = (ix >= self._lo[0]) & (ix < self._hi[0]) & (iy >= self._lo[1]) & (iy < self._hi[1])
        if not np.all(inb):
            ix, iy, mu = ix[inb], iy[inb], readings.mu_y_m[inb]
        else:
            mu = readings.mu_y_m
        if ix.size == 0:
            return 0
        g = self.model.lookup(mu, readings.sigma_y_m)
        live = g[:, 0] > 0.0  # a cell whose lowest level gains nothing gains nothing at all
        if not np.all(live):
            ix, iy, g = ix[live], iy[live], g[live]
        if ix.size == 0:
            return 0
        t = self.tile
        tx, ty = ix // t, iy // t
        keys = (tx - tx.min()) * (int(ty.max() - ty.min()) + 1) + (ty - ty.min())
        order = np.argsort(keys, kind="stable")
        keys_sorted = keys[order]
        bounds = np.flatnonzero(np.diff(keys_sorted)) + 1
        starts = np.concatenate(([0], bounds))
        ends = np.concatenate((bounds, [keys_sorted.size]))
        new_rows: list[npt.NDArray[np.uint16]] = []
        idx_rows: list[npt.NDArray[np.int64]] = []
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            sel = order[a:b]
            key = (int(tx[sel[0]]), int(ty[sel[0]]))
            tile = self._writable(key)
            lx, ly = ix[sel] - key[0] * t, iy[sel] - key[1] * t
            old = tile[lx, ly]
            og = old.astype(np.float32) * np.float32(1.0 / _Q)
            gs = g[sel]
            comb = og + gs - og * gs
            new = np.maximum(np.rint(comb * np.float32(_Q)).astype(np.uint16), old)
            tile[lx, ly] = new
            new_rows.append(new)
            idx_rows.append(sel)
        self._refresh_dense(ix, iy, np.concatenate(idx_rows), np.concatenate(new_rows))
        self.updates += int(ix.size)
        return int(ix.size)

    def _writable(self, key: tuple[int, int]) -> npt.NDArray[np.uint16]:
        tile = self._tiles.get(key)
        if tile is None:
            tile = np.zeros((self.tile, self.tile, self.levels.count), dtype=np.uint16)
            self._tiles[key] = tile
            self._owned.add(key)
        elif key not in self._owned:
            tile = tile.copy()
            self._tiles[key] = tile
            self._owned.add(key)
        return tile

    def _refresh_dense(
        self, ix: npt.NDArray[np.int64], iy: npt.NDArray[np.int64], sel: npt.NDArray[np.int64], g_q: npt.NDArray[np.uint16]
    ) -> None:
        gx = ix[sel] - self.workspace.ix0
        gy = iy[sel] - self.workspace.iy0
        nx, ny = self.workspace.shape
        inw = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
        if not np.any(inw):
            return
        g = g_q[inw].astype(np.float64) * (1.0 / _Q)
        self._p_th[gx[inw], gy[inw]] = g[:, self.levels.th_index]
        self._mean[gx[inw], gy[inw]] = self.levels.mean(g)

    # ------------------------------------------------------------------------------------ state

    def snapshot(self) -> MapSnapshot:
        """The current state; later writes copy the tiles they touch."""
        self._owned.clear()
        return MapSnapshot(dict(self._tiles), self._p_th.copy(), self._mean.copy(), self._carry_m, self.updates)

    def restore(self, snap: MapSnapshot) -> None:
        """Return to a snapshot (which stays valid and can be restored again)."""
        self._tiles = dict(snap.tiles)
        self._owned = set()
        self._p_th = snap.p_th.copy()
        self._mean = snap.mean.copy()
        self._carry_m = snap.carry_m

    # ------------------------------------------------------------------------------------ queries

    def distribution(self, ix: int, iy: int) -> npt.NDArray[np.float64]:
        """(K,) P(W >= w_k) of one cell."""
        t = self.tile
        tile = self._tiles.get((ix // t, iy // t))
        if tile is None:
            return np.zeros(self.levels.count)
        return tile[ix % t, iy % t].astype(np.float64) / _Q

    @property
    def prob_covered_grid(self) -> F32Array:
        """(nx, ny) P(W >= w_th) over the workspace box (read-only view)."""
        v = self._p_th.view()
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
        return self._p_th >= np.float32(self.cfg.p2 - 0.5 / _Q)

    def metrics(self) -> CoverageMetrics:
        mask = self.workspace.mask
        n = int(mask.sum())
        frac = float(self.covered_grid()[mask].mean()) if n else 0.0
        mean = float(self._mean[mask].astype(np.float64).mean()) if n else 0.5
        return CoverageMetrics(frac, mean, n, self.cfg.is_complete(frac, mean))

    @property
    def tile_count(self) -> int:
        return len(self._tiles)

    def memory_bytes(self) -> int:
        """Bytes held by tiles and dense grids (tiles shared with snapshots counted once here)."""
        per_tile = self.tile * self.tile * self.levels.count * 2
        return per_tile * len(self._tiles) + self._p_th.nbytes + self._mean.nbytes
