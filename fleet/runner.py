"""The deterministic in-process mission runner: simulated vehicles, seeded, as fast as the CPU allows.

One :class:`VehicleRun` per vehicle couples the simulator (truth and sensors) with the vehicle's own
pure core: odometry, the sliding-window coverage estimator, the planner and the guidance. Time is
simulated in keyframe steps. :func:`run_mission` runs every vehicle to the end of its survey and writes
``result.json`` and the pictures.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.config import Config, VehicleConfig
from fleet.rejections import RejectionCounter
from fleet.simulator import GuidanceCommand, VehicleSimulator
from vehicle_agent.beliefs import Odometry, PositionFix, yaw_from_heading
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.guidance import SurveyGuidance
from vehicle_agent.odometry import OdometryBuilder
from vehicle_agent.planner import make_planner
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.smoother import TrajectorySmoother
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

__all__ = ["VehicleRun", "build_sensor_curve", "run_mission"]

_log = logging.getLogger(__name__)


def build_sensor_curve(cfg: Config) -> SensorCurve:
    s = cfg.sensor
    if s.model == "csv":
        return SensorCurve.from_csv(cfg.resolve(s.csv_path))
    return SensorCurve.parametric(
        nadir_confidence=s.nadir_confidence,
        plateau_confidence=s.plateau_confidence,
        plateau_start_m=s.plateau_start_m,
        plateau_end_m=s.plateau_end_m,
        fade_end_m=s.fade_end_m,
    )


@dataclass
class VehicleRun:
    """One simulated vehicle and its on-board core, stepped one keyframe at a time."""

    name: str
    cfg: Config
    vehicle: VehicleConfig
    model: SingleReadingModel
    rng: np.random.Generator
    sim: VehicleSimulator = field(init=False)
    estimator: CoverageEstimator = field(init=False)
    truth: TruthCoverage = field(init=False)
    t_s: float = 0.0
    done: bool = False
    gps_fixes: int = 0
    rejections: RejectionCounter = field(init=False)
    est_track: list[tuple[float, float]] = field(default_factory=list)
    fixes: list[tuple[float, float]] = field(default_factory=list)
    record_events: bool = False
    events: list[tuple[Odometry, bool, PositionFix | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        cfg, v = self.cfg, self.vehicle
        ws = Workspace.from_polygon(v.polygon, cfg.coverage.cell_m)
        self.sim = VehicleSimulator(v, cfg.noise, cfg.current, cfg.planner.gps_fix_interval_s, self.rng)
        self.rejections = RejectionCounter(f"vehicle {self.name}")
        heading0 = self.sim.compass_heading_rad
        self.start_yaw_rad = yaw_from_heading(heading0)
        self.odometry = OdometryBuilder(
            cfg.noise, initial_heading_rad=heading0, max_turn_rate_dps=v.max_turn_rate_dps, rejections=self.rejections
        )
        # The vehicle starts at the surface with a known position (a GPS-quality prior) and its compass yaw.
        smoother = TrajectorySmoother(
            cfg.estimator, t0_s=0.0, east_m=v.start_east_m, north_m=v.start_north_m, yaw_rad=self.start_yaw_rad
        )
        cmap = CoverageMap(self.model, ws, cfg.coverage)
        self.estimator = CoverageEstimator(smoother, cmap)
        self.truth = TruthCoverage(self.model.curve, ws, cfg.coverage.w_th)
        self.planner = make_planner(
            cfg.mission.planner, workspace=ws, model=self.model, planner_cfg=cfg.planner, vehicle_cfg=v,
            coverage_cfg=cfg.coverage, noise_cfg=cfg.noise, estimator_cfg=cfg.estimator,
        )
        self.guidance = SurveyGuidance(self.planner, cmap, planner_cfg=cfg.planner, vehicle_cfg=v)
        self._prev_truth = self.sim.truth
        self.est_track.append((v.start_east_m, v.start_north_m))

    @property
    def workspace(self) -> Workspace:
        return self.estimator.coverage.workspace

    def step(self) -> None:
        """Advance one keyframe: guidance, simulation, estimation, coverage."""
        if self.done:
            return
        dt = self.cfg.estimator.keyframe_s
        est = self.estimator
        belief = est.belief()
        out = self.guidance.step(self.t_s, belief, pose_cov=est.smoother.cov_pose(est.newest))
        if out.phase == "done" or self.t_s >= self.cfg.mission.max_duration_s:
            self.done = True
            return
        frame = self.sim.step(dt, GuidanceCommand(out.yaw_rad, out.speed_mps, out.surface))
        self.t_s = frame.t_s
        odo = self.odometry.build(frame.t_s, frame.dt_s, frame.dvl_body_mps, frame.compass_heading_rad)
        est.add_keyframe(odo, recording=out.recording)
        truth = self.sim.truth
        if out.recording:
            p = self._prev_truth
            self.truth.record_segment(p.east_m, p.north_m, p.yaw_rad, truth.east_m, truth.north_m, truth.yaw_rad)
        self._prev_truth = truth
        fix = self.odometry.accept_fix(frame.gps)
        if self.record_events:
            self.events.append((odo, out.recording, fix))
        if fix is not None:
            est.add_position_fix(fix)
            est.global_update()
            self.gps_fixes += 1
            self.fixes.append((fix.east_m, fix.north_m))
        b = est.belief()
        self.est_track.append((b.east_m, b.north_m))

    # ------------------------------------------------------------------------------------ results

    def true_track(self) -> npt.NDArray[np.float64]:
        tr = np.array([(self.vehicle.start_east_m, self.vehicle.start_north_m)] + [(e, n) for _, e, n, _ in self.sim.truth_track])
        return tr

    def summary(self) -> dict[str, Any]:
        est = self.estimator
        m = est.coverage.metrics()
        tr = self.true_track()
        path = float(np.hypot(np.diff(tr[:, 0]), np.diff(tr[:, 1])).sum())
        b = est.belief()
        err = math.hypot(b.east_m - self.sim.truth.east_m, b.north_m - self.sim.truth.north_m)
        windows = [u.keyframes for u in est.updates]
        return {
            "path_length_m": path,
            "duration_s": self.t_s,
            "complete": m.complete,
            "estimate": {"fraction_covered": m.fraction_covered, "mean_confidence": m.mean_confidence},
            "truth": {"fraction_covered": self.truth.fraction_covered(), "mean_confidence": self.truth.mean_confidence()},
            "cells": m.cells,
            "gps_fixes": self.gps_fixes,
            "final_cov_trace_m2": float(np.trace(b.cov_en_m2)),
            "final_position_error_m": err,
            "tracks": sum(1 for leg in self.planner.planned_tracks() if not leg.projected),
            "last_spacing_m": self.planner.spacing_m,
            "global_updates": len(est.updates),
            "max_window_keyframes": max(windows) if windows else est.smoother.window_size,
            "rejected": self.rejections.as_dict(),
        }


def _write_pictures(run: VehicleRun, out: Path) -> None:
    from fleet.plots import save_map_png, save_tracks_png

    cmap = run.estimator.coverage
    m = cmap.metrics()
    save_map_png(
        cmap.prob_covered_grid, run.workspace, out / f"{run.name}_estimate_coverage.png", vmin=0.0, vmax=1.0,
        title=f"{run.name} estimated P(W ≥ w_th): covered {m.fraction_covered:.3f}, mean conf {m.mean_confidence:.3f}",
        label="P(W ≥ w_th)",
    )
    save_map_png(
        run.truth.confidence, run.workspace, out / f"{run.name}_truth_coverage.png",
        title=f"{run.name} ground truth: covered {run.truth.fraction_covered():.3f}, mean conf {run.truth.mean_confidence():.3f}",
        label="true confidence",
    )
    planned = [
        leg.waypoints_en_m or ((leg.start_east_m, leg.start_north_m), (leg.end_east_m, leg.end_north_m))
        for leg in run.planner.planned_tracks()
    ]
    save_tracks_png(
        run.workspace, out / f"{run.name}_tracks.png", true_track=run.true_track(), estimated_track=np.array(run.est_track),
        planned=planned, gps_fixes=np.array(run.fixes) if run.fixes else None,
        title=f"{run.name}: {run.cfg.mission.planner} planner",
    )


def run_mission(cfg: Config, out: Path | None, *, progress: bool = False) -> dict[str, Any]:
    """Run every vehicle to the end of its survey; write results to ``out`` (if given) and return them."""
    ss = np.random.SeedSequence(cfg.mission.seed)
    curve = build_sensor_curve(cfg)
    model = SingleReadingModel(curve, ConfidenceLevels(cfg.coverage.levels, cfg.coverage.w_th))
    runs = [
        VehicleRun(name, cfg, v, model, np.random.default_rng(child))
        for (name, v), child in zip(cfg.vehicles.items(), ss.spawn(len(cfg.vehicles)), strict=True)
    ]
    bar = None
    if progress:
        from tqdm import tqdm

        # Progress is coverage: the estimated fraction of cells covered, against the completion fraction P1.
        bar = tqdm(total=100, unit="%", desc=f"{cfg.mission.name} coverage", leave=False,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")
    shown_t = -1
    while not all(r.done for r in runs):
        for r in runs:
            r.step()
        t = max(r.t_s for r in runs)
        if bar is not None and int(t) // 30 != shown_t:
            shown_t = int(t) // 30
            frac = min(r.estimator.coverage.metrics().fraction_covered for r in runs)
            bar.n = min(100, int(100 * frac / cfg.coverage.p1))
            bar.set_postfix_str(f"sim {t:,.0f} s, covered {frac:.3f}")
    if bar is not None:
        bar.close()
    result: dict[str, Any] = {
        "mission": cfg.mission.name,
        "planner": cfg.mission.planner,
        "seed": cfg.mission.seed,
        "pass_credit": cfg.coverage.pass_credit,
        "criterion": {"w_th": cfg.coverage.w_th, "p1": cfg.coverage.p1, "p2": cfg.coverage.p2},
        "vehicles": {r.name: r.summary() for r in runs},
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
        for r in runs:
            _write_pictures(r, out)
    return result
