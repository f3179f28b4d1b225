"""Replay a logged survey (MOOS alog) through the coverage engine.

Users with logs from the paper's stack check a past survey: the track (``RTK_X,RTK_Y`` for ground truth or
``NAV_X,NAV_Y`` for the vehicle's own estimate) with either a fixed position sigma or the logged variances
(``SIGMA_XX,SIGMA_YY``) becomes a sequence of pose beliefs, and every consecutive pair is recorded into a
:class:`~vehicle_agent.coverage_map.CoverageMap`. The heading at each sample is the direction of travel
over ``heading_window_m`` of path either side (the logs carry no heading; GPS jitter makes the direction
between two consecutive 5 Hz samples meaningless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from commands.alog import read_alog_series
from fleet.config import CoverageConfig, PassCredit
from fleet.errors import InputError
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.coverage_map import CoverageMap, CoverageMetrics
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.workspace import Workspace

__all__ = ["ReplayResult", "replay_alog", "write_authors_csv"]


@dataclass(frozen=True)
class ReplayResult:
    """What a replay produced: the map, its metrics and bookkeeping."""

    coverage: CoverageMap
    metrics: CoverageMetrics
    path_length_m: float
    samples: int
    skipped_lines: int
    track: npt.NDArray[np.float64]

    def as_dict(self) -> dict[str, object]:
        return {
            "mean_confidence": self.metrics.mean_confidence,
            "fraction_covered": self.metrics.fraction_covered,
            "complete": self.metrics.complete,
            "path_length_m": self.path_length_m,
            "cells": self.metrics.cells,
            "samples": self.samples,
            "skipped_lines": self.skipped_lines,
            "pass_credit": self.coverage.cfg.pass_credit,
            "levels": self.coverage.levels.count,
        }


def _headings(track: npt.NDArray[np.float64], window_m: float) -> npt.NDArray[np.float64]:
    seg = np.hypot(np.diff(track[:, 1]), np.diff(track[:, 2]))
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    ia = np.searchsorted(arc, arc - window_m)
    ib = np.clip(np.searchsorted(arc, arc + window_m), 0, arc.size - 1)
    return np.arctan2(track[ib, 2] - track[ia, 2], track[ib, 1] - track[ia, 1])


def replay_alog(
    alog: str | Path,
    *,
    xy_keys: tuple[str, str],
    workspace: tuple[tuple[float, float], ...],
    curve: SensorCurve,
    sigma_m: float | None = 1.0,
    sigma_alog: str | Path | None = None,
    sigma_keys: tuple[str, str] = ("SIGMA_XX", "SIGMA_YY"),
    pass_credit: PassCredit = "per-sample",
    levels: int = 64,
    w_th: float = 0.95,
    p2: float = 0.5,
    p1: float = 0.99,
    cell_m: float = 1.0,
    heading_window_m: float = 2.0,
) -> ReplayResult:
    """Compute the coverage map of a logged track."""
    series = read_alog_series(alog, xy_keys)
    track = series.paired(*xy_keys)
    skipped = series.skipped
    if track.shape[0] < 2:
        raise InputError(f"alog {alog}: fewer than two {xy_keys[0]}/{xy_keys[1]} samples")
    if sigma_alog is not None:
        ss = read_alog_series(sigma_alog, sigma_keys)
        skipped += ss.skipped
        var = ss.paired(*sigma_keys)
        # Each track sample takes the latest variance logged at or before it (the first one before that).
        j = np.clip(np.searchsorted(var[:, 0], track[:, 0], side="right") - 1, 0, var.shape[0] - 1)
        var_e, var_n = var[j, 1], var[j, 2]
    else:
        if sigma_m is None or not sigma_m >= 0 or not math.isfinite(sigma_m):
            raise InputError(f"sigma must be a finite standard deviation >= 0 m, got {sigma_m!r}")
        var_e = var_n = np.full(track.shape[0], sigma_m**2)
    if np.any(var_e < 0) or np.any(var_n < 0):
        raise InputError("logged variances must be >= 0")
    cfg = CoverageConfig(cell_m=cell_m, levels=levels, w_th=w_th, p2=p2, p1=p1, pass_credit=pass_credit)
    model = SingleReadingModel(curve, ConfidenceLevels(levels, w_th))
    ws = Workspace.from_polygon(workspace, cell_m)
    cmap = CoverageMap(model, ws, cfg)
    yaw = _headings(track, heading_window_m)
    seg = np.hypot(np.diff(track[:, 1]), np.diff(track[:, 2]))
    beliefs = [
        PoseBelief(float(t), float(e), float(n), float(y), np.diag([ve, vn]))
        for (t, e, n), y, ve, vn in zip(track.tolist(), yaw.tolist(), var_e.tolist(), var_n.tolist(), strict=True)
    ]
    for i in range(len(beliefs) - 1):
        if seg[i] > 1e-6:
            cmap.record_segment(beliefs[i], beliefs[i + 1])
    return ReplayResult(cmap, cmap.metrics(), float(seg.sum()), int(track.shape[0]), skipped, track)


def write_authors_csv(grid: npt.NDArray[np.float32], path: str | Path, per_line: int = 200) -> None:
    """Write an (nx, ny) grid in the authors' CSV layout: x outer (west to east), y inner (south to north)."""
    flat = np.asarray(grid, dtype=np.float64).ravel(order="C")
    lines = []
    for i in range(0, flat.size, per_line):
        lines.append(", ".join(f"{v:.6g}" for v in flat[i : i + per_line]) + ",")
    Path(path).write_text("\n".join(lines) + "\n")


def read_authors_csv(path: str | Path, shape: tuple[int, int]) -> npt.NDArray[np.float64]:
    """Read a map in the authors' CSV layout into an (nx, ny) grid."""
    text = Path(path).read_text().replace("\n", ",")
    vals = [float(v) for v in text.split(",") if v.strip()]
    if len(vals) != shape[0] * shape[1]:
        raise InputError(f"{path}: expected {shape[0] * shape[1]} values, found {len(vals)}")
    return np.array(vals).reshape(shape)
