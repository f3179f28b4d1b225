"""One vehicle's on-board core, independent of where its sensor data come from.

:class:`VehicleCore` couples the odometry builder, the sliding-window coverage estimator, the planner and
the guidance of one vehicle, and (in a team) its cooperative estimator. It is a pure object: no threads, no
I/O, no clock. The same core runs

* in the deterministic in-process runner (:mod:`simulation.runner`), fed by a :class:`~simulation.vehicle.VehicleSimulator`;
* in the vehicle agent process, fed by a driver: the simulator over Zenoh, or an autopilot over MAVLink.

One step of the loop, per keyframe::

    out = core.command()            # what to ask of the vehicle for the next keyframe
    ...                             # the driver moves the vehicle and measures one keyframe
    core.on_frame(frame)            # odometry, coverage, a GPS fix and its global update

In a team, between steps, the owner also calls :meth:`VehicleCore.make_packet` at the start of each of the
vehicle's TDMA slots and :meth:`VehicleCore.on_arrival` for every acoustic arrival.

Concurrency: not thread-safe; owned by the one thread that runs the vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from fleet.config import Config, VehicleConfig
from fleet.rejections import RejectionCounter
from fleet.wire.messages import AcousticRx
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix, SensorFrame, yaw_from_heading
from vehicle_agent.cooperative import CooperativeEstimator
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.guidance import GuidanceOutput, SurveyGuidance
from vehicle_agent.odometry import OdometryBuilder
from vehicle_agent.planner import make_planner
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.smoother import TrajectorySmoother
from vehicle_agent.workspace import Workspace

__all__ = ["VehicleCore"]


class VehicleCore:
    """The estimator, coverage map, planner and guidance of one vehicle.

    Args:
        name: The vehicle's name (a key of ``cfg.vehicles``).
        cfg: The mission.
        model: The single-reading coverage model (shared, read-only).
        initial_heading_rad: The compass heading at the start (clockwise from north), which starts the
            odometry's heading and the prior's yaw.
        rejections: Where rejected readings are counted (default: a new counter for this vehicle).
    """

    def __init__(
        self,
        name: str,
        cfg: Config,
        model: SingleReadingModel,
        *,
        initial_heading_rad: float,
        rejections: RejectionCounter | None = None,
    ) -> None:
        v: VehicleConfig = cfg.vehicles[name]
        self.name = name
        self.cfg = cfg
        self.vehicle = v
        self.rejections = rejections if rejections is not None else RejectionCounter(f"vehicle {name}")
        ws = Workspace.from_polygon(v.polygon, cfg.coverage.cell_m)
        self.start_yaw_rad = yaw_from_heading(initial_heading_rad)
        self.odometry = OdometryBuilder(
            cfg.noise,
            initial_heading_rad=initial_heading_rad,
            max_turn_rate_dps=v.max_turn_rate_dps,
            rejections=self.rejections,
        )
        # The vehicle starts at the surface with a known position (a GPS-quality prior) and its compass yaw.
        smoother = TrajectorySmoother(
            cfg.estimator, t0_s=0.0, east_m=v.start_east_m, north_m=v.start_north_m, yaw_rad=self.start_yaw_rad
        )
        cmap = CoverageMap(model, ws, cfg.coverage)
        self.estimator = CoverageEstimator(smoother, cmap)
        self.planner = make_planner(
            cfg.mission.planner, workspace=ws, model=model, planner_cfg=cfg.planner, vehicle_cfg=v,
            coverage_cfg=cfg.coverage, noise_cfg=cfg.noise, estimator_cfg=cfg.estimator,
        )
        self.guidance = SurveyGuidance(self.planner, cmap, planner_cfg=cfg.planner, vehicle_cfg=v)
        self.t_s = 0.0
        self.done = False
        self.gps_fixes = 0
        self.last_output: GuidanceOutput | None = None
        self.last_odometry: Odometry | None = None
        self.est_track: list[tuple[float, float]] = [(v.start_east_m, v.start_north_m)]
        self.fixes: list[tuple[float, float]] = []
        self.fix_times: list[float] = []
        self.est_path_m = 0.0
        self.depth_m = 0.0
        self._arrivals: list[AcousticRx] = []
        self._slots_done: set[int] = set()
        self.est_track_times: list[float] = [0.0]
        # Cooperative estimation when the vehicle has teammates and may talk to them.
        self.coop: CooperativeEstimator | None = None
        if len(cfg.vehicles) > 1 and cfg.channel.comms:
            self.coop = CooperativeEstimator(name, cfg, smoother, self.rejections)

    # ------------------------------------------------------------------------------------ the loop

    @property
    def workspace(self) -> Workspace:
        return self.estimator.coverage.workspace

    @property
    def coverage(self) -> CoverageMap:
        return self.estimator.coverage

    def belief(self) -> PoseBelief:
        """The newest pose's belief."""
        return self.estimator.belief()

    def command(self) -> GuidanceOutput | None:
        """What to ask of the vehicle over the next keyframe; None (and ``done``) when the survey is over."""
        if self.done:
            return None
        est = self.estimator
        out = self.guidance.step(self.t_s, est.belief(), pose_cov=est.smoother.cov_pose(est.newest))
        if out.phase == "done" or self.t_s >= self.cfg.mission.max_duration_s:
            self.done = True
            self.last_output = out
            return None
        self.last_output = out
        return out

    def on_frame(self, frame: SensorFrame) -> PositionFix | None:
        """Add one keyframe of sensor data (the interval after the last :meth:`command`).

        Returns:
            The GPS fix that was accepted with this frame (after which the global update has run), or None.
        """
        out = self.last_output
        if frame.recording is not None:  # the vehicle's word: what its sonar did over the interval
            recording = frame.recording
        else:
            recording = bool(out.recording) if out is not None else False
        est = self.estimator
        self.t_s = frame.t_s
        odo = self.odometry.build(
            frame.t_s, frame.dt_s, frame.dvl_body_mps, frame.compass_heading_rad, dvl_gap_s=frame.dvl_gap_s
        )
        k = est.add_keyframe(odo, recording=recording)
        self.last_odometry = odo
        if math.isfinite(frame.depth_m):
            self.depth_m = frame.depth_m
        if self.coop is not None:
            self.coop.on_keyframe(k, odo)
        fix = self.odometry.accept_fix(frame.gps)
        if fix is not None:
            est.add_position_fix(fix)
            if self.coop is not None:
                self.coop.on_fix(fix, k)
            self.global_update()
            self.gps_fixes += 1
            self.fixes.append((fix.east_m, fix.north_m))
            self.fix_times.append(fix.t_s)
        if self.coop is not None and self._arrivals:
            self._use_arrivals()
        b = est.belief()
        pe, pn = self.est_track[-1]
        self.est_path_m += math.hypot(b.east_m - pe, b.north_m - pn)
        self.est_track.append((b.east_m, b.north_m))
        self.est_track_times.append(frame.t_s)
        return fix

    def global_update(self) -> None:
        """Run a pending global update (re-solve the window and recompute coverage from t_sw)."""
        bound = self.coop.max_window_start() if self.coop is not None else None
        self.estimator.global_update(max_window_start=bound)

    # ------------------------------------------------------------------------------------ acoustic comms

    def slot_due(self, t_s: float) -> int | None:
        """The index of this vehicle's TDMA slot that starts at ``t_s`` (a keyframe time), or None.

        The owner calls it after each :meth:`on_frame` and, when it returns a slot, transmits
        :meth:`make_packet` of it at that slot's start time (``slot * channel.tdma_slot_s``). A slot is due
        once, at the first keyframe at or after its start.
        """
        if self.coop is None:
            return None
        # This vehicle's latest slot starting at or before t_s; due if it started after the previous
        # keyframe (a keyframe a little late on the slot start still sends, with its pose).
        slot = self.coop.schedule.latest_slot_before(self.name, t_s + 1e-3)
        prev_t = self.est_track_times[-2] if len(self.est_track_times) > 1 else -math.inf
        if slot is None or slot in self._slots_done or self.coop.schedule.time_of(slot) <= prev_t + 1e-6:
            return None
        self._slots_done.add(slot)
        return slot

    def make_packet(self, slot: int) -> bytes | None:
        """The cooperative packet for ``slot`` (bit-packed, :mod:`fleet.wire.packet`); None: nothing to send."""
        if self.coop is None:
            return None
        return self.coop.make_packet(slot, self.depth_m)

    def on_arrival(self, rx: AcousticRx) -> None:
        """An acoustic arrival from a teammate (delivered, partial, or range-only), at ``rx.arrival_time_s``.

        Arrivals may come before the keyframe at their send time exists (a lagging driver); they are used
        once it does. Malformed payloads are counted in :attr:`rejections`, never raised outside strict
        mode.
        """
        if self.coop is None:
            return
        self._arrivals.append(rx)
        self._use_arrivals()

    def _use_arrivals(self) -> None:
        assert self.coop is not None
        changed = False
        keep: list[AcousticRx] = []
        for rx in self._arrivals:
            if rx.send_time_s > self.t_s + 1e-6:
                keep.append(rx)
                continue
            changed |= self.coop.on_arrival(rx, self.depth_m)
        self._arrivals = keep
        if changed:
            self.global_update()

    def teammate_graph(
        self,
    ) -> tuple[list[str], list[tuple[float, float, float, float]], list[str], list[tuple[float, float, float]]]:
        """Teammates' poses in the local multi-vehicle graph ``(t, east, north, yaw)`` and the range factors
        ``(own t, teammate t, range)``, each with its teammate's name (for the dashboard's pose graph)."""
        if self.coop is None:
            return [], [], [], []
        return self.coop.graph()

    def acomms_summary(self) -> dict[str, Any]:
        """``sent``, ``received``, ``max_packet_bytes``, ``mean_packet_bytes`` (``result.json``'s ``acomms``)."""
        if self.coop is None:
            return {"sent": 0, "received": 0, "max_packet_bytes": 0, "mean_packet_bytes": 0.0}
        return self.coop.summary()

    # ------------------------------------------------------------------------------------ results

    def summary(self) -> dict[str, Any]:
        """The estimator's own results (``result.json``'s per-vehicle fields that need no truth)."""
        est = self.estimator
        m = est.coverage.metrics()
        b = est.belief()
        windows = [u.keyframes for u in est.updates]
        sigma = self.planner.planning_sigma
        return {
            "duration_s": self.t_s,
            "complete": m.complete,
            "estimate": {"fraction_covered": m.fraction_covered, "mean_confidence": m.mean_confidence},
            "cells": m.cells,
            "gps_fixes": self.gps_fixes,
            "final_cov_trace_m2": float(np.trace(b.cov_en_m2)),
            "tracks": sum(1 for leg in self.planner.planned_tracks() if not leg.projected),
            "last_spacing_m": self.planner.spacing_m,
            # A lawnmower's one planning sigma and where it comes from (derived, or an override); None: adaptive.
            "planner_sigma_m": sigma.sigma_m if sigma is not None else None,
            "planner_sigma_source": sigma.source if sigma is not None else None,
            "global_updates": len(est.updates),
            "recorded_keyframes": est.recorded_intervals,
            "max_window_keyframes": max(windows) if windows else est.smoother.window_size,
            "rejected": self.rejections.as_dict(),
        }

    def planned_polylines(self) -> list[Sequence[tuple[float, float]]]:
        """Every planned leg (flown, current and projected) as a polyline of (east, north) points."""
        return [
            leg.waypoints_en_m or ((leg.start_east_m, leg.start_north_m), (leg.end_east_m, leg.end_north_m))
            for leg in self.planner.planned_tracks()
        ]
