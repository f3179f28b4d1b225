"""The ground truth of a vehicle simulated by ``fleet mavsim``: its truth log through the sensor curve.

``fleet mavsim --truth-log PATH`` appends every simulation step's truth (``t_s,boot_s,east_m,north_m,
depth_m,yaw_rad``); run by ``fleet up`` (with ``--epoch``) its ``t_s`` is the fleet's mission time, the
agent's clock. The MAVLink agent driver notes when the guidance recorded (``driver_stats.recording_s``).
From the two, :func:`mavsim_truth` computes what :mod:`simulation.sim_process` records for a ``driver = "sim"``
vehicle: the true track through the sensor curve over the recording intervals, one segment per keyframe
(:class:`~vehicle_agent.truth_coverage.TruthCoverage`), the true path length and the final true position.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleet.config import Config
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

__all__ = ["MavsimTruth", "TruthTrack", "mavsim_truth", "read_truth_log"]

_COLUMNS = ("t_s", "boot_s", "east_m", "north_m", "depth_m", "yaw_rad")


@dataclass(frozen=True)
class TruthTrack:
    """A truth log's rows in time order.

    Attributes:
        t_s: (n,) simulated time (s), strictly increasing.
        east_m, north_m, yaw_rad: (n,) the true pose (local ENU frame; yaw counter-clockwise from east).
        bad_rows: rows that were not six finite numbers, or went back in time (skipped).
    """

    t_s: npt.NDArray[np.float64]
    east_m: npt.NDArray[np.float64]
    north_m: npt.NDArray[np.float64]
    yaw_rad: npt.NDArray[np.float64]
    bad_rows: int

    def at(self, t_s: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64],
                                                        npt.NDArray[np.float64]]:
        """(east, north, yaw) at the times ``t_s`` (linear, the yaw unwrapped; held beyond the ends)."""
        yaw = np.unwrap(self.yaw_rad)
        return (np.interp(t_s, self.t_s, self.east_m), np.interp(t_s, self.t_s, self.north_m),
                np.interp(t_s, self.t_s, yaw))


def read_truth_log(path: Path) -> TruthTrack:
    """A truth log; rows that cannot be read are counted in ``bad_rows``, never raised.

    Raises:
        OSError: the file cannot be read.
    """
    rows: list[tuple[float, float, float, float]] = []
    bad = 0
    with path.open(encoding="utf-8", errors="replace") as f:
        for i, line in enumerate(f):
            parts = line.strip().split(",")
            if i == 0 and parts == list(_COLUMNS):
                continue
            try:
                values = [float(p) for p in parts]
            except ValueError:
                bad += 1
                continue
            if len(values) != len(_COLUMNS) or not all(math.isfinite(v) for v in values):
                bad += 1
                continue
            t, _boot, east, north, _depth, yaw = values
            if rows and t <= rows[-1][0]:
                bad += 1
                continue
            rows.append((t, east, north, yaw))
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return TruthTrack(t_s=a[:, 0], east_m=a[:, 1], north_m=a[:, 2], yaw_rad=a[:, 3], bad_rows=bad)


@dataclass(frozen=True)
class MavsimTruth:
    """One vehicle's ground truth, as ``sim.json`` and ``sim_<name>.npz`` have it for a simulated one.

    Attributes:
        confidence: (nx, ny) float32 true confidence over the workspace box.
        track: (n, 3) ``[t_s, east_m, north_m]`` from the first truth to ``t_end_s``, one row per keyframe.
        fraction_covered, mean_confidence: over the workspace.
        path_length_m: the true path up to ``t_end_s`` (m).
        final_east_m, final_north_m: the true position at ``t_end_s``.
        rows, bad_rows: truth log rows read and skipped.
    """

    confidence: npt.NDArray[np.float32]
    track: npt.NDArray[np.float64]
    fraction_covered: float
    mean_confidence: float
    path_length_m: float
    final_east_m: float
    final_north_m: float
    rows: int
    bad_rows: int


def mavsim_truth(cfg: Config, name: str, log_path: Path, recording_s: Sequence[Sequence[float]],
                 t_end_s: float) -> MavsimTruth | None:
    """The ground truth of vehicle ``name`` from mavsim's truth log and the guidance's recording intervals
    (both on the mission clock) up to ``t_end_s``; None when the log has no usable row.

    Raises:
        OSError: the log cannot be read.
    """
    from vehicle_agent.sensor_curve import SensorCurve

    track = read_truth_log(log_path)
    if len(track.t_s) == 0:
        return None
    kf = cfg.estimator.keyframe_s
    ws = Workspace.from_polygon(cfg.vehicles[name].polygon, cfg.coverage.cell_m)
    truth = TruthCoverage(SensorCurve.from_config(cfg), ws, cfg.coverage.w_th)
    for interval in recording_s:
        if len(interval) != 2 or not all(math.isfinite(float(v)) for v in interval):
            continue
        t0, t1 = max(float(interval[0]), float(track.t_s[0])), min(float(interval[1]), float(track.t_s[-1]))
        if t1 <= t0:
            continue
        times = np.append(np.arange(t0, t1, kf), t1)  # one segment per keyframe, as the simulator records
        e, n, y = track.at(times)
        for i in range(len(times) - 1):
            truth.record_segment(e[i], n[i], y[i], e[i + 1], n[i + 1], y[i + 1])
    t_first = float(track.t_s[0])
    t_last = min(max(t_end_s, t_first), float(track.t_s[-1]))
    times = np.append(np.arange(t_first, t_last, kf), t_last)
    e, n, _ = track.at(times)
    path = float(np.hypot(np.diff(e), np.diff(n)).sum()) if len(times) > 1 else 0.0
    return MavsimTruth(
        confidence=truth.confidence,
        track=np.column_stack([times, e, n]),
        fraction_covered=truth.fraction_covered(),
        mean_confidence=truth.mean_confidence(),
        path_length_m=path,
        final_east_m=float(e[-1]),
        final_north_m=float(n[-1]),
        rows=len(track.t_s),
        bad_rows=track.bad_rows,
    )
