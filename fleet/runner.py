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
from vehicle_agent.agent_core import VehicleCore
from vehicle_agent.beliefs import Odometry, PositionFix
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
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
    """One simulated vehicle (truth and sensors) and its on-board core, stepped one keyframe at a time."""

    name: str
    cfg: Config
    vehicle: VehicleConfig
    model: SingleReadingModel
    rng: np.random.Generator
    sim: VehicleSimulator = field(init=False)
    core: VehicleCore = field(init=False)
    truth: TruthCoverage = field(init=False)
    rejections: RejectionCounter = field(init=False)
    record_events: bool = False
    events: list[tuple[Odometry, bool, PositionFix | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        cfg, v = self.cfg, self.vehicle
        self.sim = VehicleSimulator(v, cfg.noise, cfg.current, cfg.planner.gps_fix_interval_s, self.rng)
        self.rejections = RejectionCounter(f"vehicle {self.name}")
        self.core = VehicleCore(
            self.name, cfg, self.model, initial_heading_rad=self.sim.compass_heading_rad, rejections=self.rejections
        )
        self.truth = TruthCoverage(self.model.curve, self.core.workspace, cfg.coverage.w_th)
        self._prev_truth = self.sim.truth

    # The core's state, under the names the experiments and tests use.
    @property
    def estimator(self) -> CoverageEstimator:
        return self.core.estimator

    @property
    def planner(self) -> Any:
        return self.core.planner

    @property
    def workspace(self) -> Workspace:
        return self.core.workspace

    @property
    def t_s(self) -> float:
        return self.core.t_s

    @property
    def done(self) -> bool:
        return self.core.done

    @property
    def gps_fixes(self) -> int:
        return self.core.gps_fixes

    @property
    def est_track(self) -> list[tuple[float, float]]:
        return self.core.est_track

    @property
    def fixes(self) -> list[tuple[float, float]]:
        return self.core.fixes

    def step(self) -> None:
        """Advance one keyframe: guidance, simulation, estimation, coverage."""
        out = self.core.command()
        if out is None:
            return
        frame = self.sim.step(self.cfg.estimator.keyframe_s, GuidanceCommand(out.yaw_rad, out.speed_mps, out.surface))
        fix = self.core.on_frame(frame)
        truth = self.sim.truth
        if out.recording:
            p = self._prev_truth
            self.truth.record_segment(p.east_m, p.north_m, p.yaw_rad, truth.east_m, truth.north_m, truth.yaw_rad)
        self._prev_truth = truth
        if self.record_events and self.core.last_odometry is not None:
            self.events.append((self.core.last_odometry, out.recording, fix))

    # ------------------------------------------------------------------------------------ results

    def true_track(self) -> npt.NDArray[np.float64]:
        tr = np.array([(self.vehicle.start_east_m, self.vehicle.start_north_m)] + [(e, n) for _, e, n, _ in self.sim.truth_track])
        return tr

    def summary(self) -> dict[str, Any]:
        tr = self.true_track()
        path = float(np.hypot(np.diff(tr[:, 0]), np.diff(tr[:, 1])).sum())
        b = self.core.belief()
        err = math.hypot(b.east_m - self.sim.truth.east_m, b.north_m - self.sim.truth.north_m)
        core = self.core.summary()
        out: dict[str, Any] = {"path_length_m": path, "duration_s": core.pop("duration_s"), "complete": core.pop("complete")}
        out["estimate"] = core.pop("estimate")
        out["truth"] = {"fraction_covered": self.truth.fraction_covered(), "mean_confidence": self.truth.mean_confidence()}
        out.update(core)
        out["final_position_error_m"] = err
        return out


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
    planned = run.core.planned_polylines()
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
