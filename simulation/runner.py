"""The deterministic in-process mission runner: simulated vehicles, seeded, as fast as the CPU allows.

One :class:`VehicleRun` per vehicle couples the simulator (truth and sensors) with the vehicle's own
pure core (:class:`~vehicle_agent.agent_core.VehicleCore`: odometry, the sliding-window coverage
estimator, the cooperative estimator, the planner and the guidance). Time is simulated in keyframe steps,
every vehicle in lockstep. With a team and ``channel.comms``, each vehicle transmits at the start of its
TDMA slots through the same pure :class:`~channel_emulator.channel_model.ChannelModel` the emulator
process uses, and arrivals are handed to the receivers at the first keyframe at or after their arrival
time. :func:`run_fleet` runs every vehicle to the end of its survey; :meth:`FleetRun.result` is the
mission's record (``fleet run`` writes it, with the pictures, in :mod:`commands.run`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.router import arrival_message
from fleet.config import Config, VehicleConfig
from fleet.rejections import RejectionCounter
from fleet.results import CoverageFigures, MissionResult, VehicleMaps, VehicleResult
from fleet.seeds import channel_rng, vehicle_rngs
from simulation.vehicle import HelmCommand, VehicleSimulator
from vehicle_agent.agent_core import VehicleCore
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix
from vehicle_agent.coverage_estimator import CoverageEstimator
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

__all__ = ["FleetRun", "VehicleRun", "run_fleet", "run_mission"]

_log = logging.getLogger(__name__)

_TRIAL_TRUTH_SIGMA_M = 1.0  # the trial's ground-truth maps: the RTK track with this sigma per axis
_TRIAL_TRUTH_COV = np.eye(2) * _TRIAL_TRUTH_SIGMA_M**2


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
    # Per keyframe: time, position NEES of the newest (filtered) estimate, its covariance trace (m²); and
    # the trace as smoothed by the latest global update that still had the keyframe in its window.
    history: list[tuple[float, float, float]] = field(default_factory=list)
    smoothed_trace: list[float] = field(default_factory=list)
    _updates_seen: int = 0

    def __post_init__(self) -> None:
        cfg, v = self.cfg, self.vehicle
        self.sim = VehicleSimulator.from_config(cfg, v, self.rng)
        self.rejections = RejectionCounter(f"vehicle {self.name}")
        self.core = VehicleCore(
            self.name, cfg, self.model, initial_heading_rad=self.sim.compass_heading_rad, rejections=self.rejections
        )
        self.truth = TruthCoverage(self.model.curve, self.core.workspace, cfg.coverage.w_th)
        self._prev_truth = self.sim.truth
        # Paper mode: also the ground truth as the trial computed it (its playback maps): the true track
        # through the coverage map with a position sigma of 1 m per axis, stepping every 0.5 m.
        self.truth_trial: CoverageMap | None = None
        if cfg.coverage.criterion == "paper":
            trial_cfg = dataclasses.replace(cfg.coverage, pass_credit="per-sample")
            self.truth_trial = CoverageMap(self.model, self.core.workspace, trial_cfg)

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

    @property
    def fix_times(self) -> list[float]:
        return self.core.fix_times

    def step(self) -> None:
        """Advance one keyframe: guidance, simulation, estimation, coverage."""
        out = self.core.command()
        if out is None:
            return
        frame = self.sim.step(self.cfg.estimator.keyframe_s, HelmCommand(out.yaw_rad, out.speed_mps, out.surface))
        if not self.vehicle.gps and frame.gps is not None:
            frame = dataclasses.replace(frame, gps=None)
        fix = self.core.on_frame(frame)
        truth = self.sim.truth
        if out.recording:
            p = self._prev_truth
            self.truth.record_segment(p.east_m, p.north_m, p.yaw_rad, truth.east_m, truth.north_m, truth.yaw_rad)
            if self.truth_trial is not None:
                self.truth_trial.record_segment(
                    PoseBelief(p.t_s, p.east_m, p.north_m, p.yaw_rad, _TRIAL_TRUTH_COV),
                    PoseBelief(truth.t_s, truth.east_m, truth.north_m, truth.yaw_rad, _TRIAL_TRUTH_COV),
                )
        elif out.pass_ended and self.truth_trial is not None:
            self.truth_trial.end_pass()
        self._prev_truth = truth
        self._record_history()
        if self.record_events and self.core.last_odometry is not None:
            self.events.append((self.core.last_odometry, out.recording, fix))

    # ------------------------------------------------------------------------------------ results

    def true_track(self) -> npt.NDArray[np.float64]:
        tr = np.array([self.sim.start_en_m] + [(e, n) for _, e, n, _ in self.sim.truth_track])
        return tr

    def _record_history(self) -> None:
        b = self.core.belief()
        t = self.sim.truth
        e = np.array([t.east_m - b.east_m, t.north_m - b.north_m])
        nees = float(e @ np.linalg.solve(b.cov_en_m2, e))
        trace = float(np.trace(b.cov_en_m2))
        self.history.append((b.t_s, nees, trace))
        self.smoothed_trace.append(trace)

    def refresh_smoothed(self) -> None:
        """After global updates: the smoothed covariance trace of every keyframe still in the window."""
        est = self.core.estimator
        if len(est.updates) == self._updates_seen:
            return
        self._updates_seen = len(est.updates)
        sm = est.smoother
        for k in range(sm.window_start, sm.num_keyframes):
            if 1 <= k <= len(self.smoothed_trace):
                self.smoothed_trace[k - 1] = sm.trace_position_cov(k)

    def history_dict(self, every_s: float = 10.0) -> dict[str, list[float]]:
        """Filtered and smoothed covariance traces and NEES, every ``every_s`` (for plots)."""
        step = max(1, round(every_s / self.cfg.estimator.keyframe_s))
        h = self.history[::step]
        return {
            "t_s": [x[0] for x in h],
            "nees": [x[1] for x in h],
            "filtered_trace_m2": [x[2] for x in h],
            "smoothed_trace_m2": self.smoothed_trace[::step],
        }

    def true_position(self) -> tuple[float, float, float]:
        t = self.sim.truth
        return (t.east_m, t.north_m, t.depth_m)

    def result(self) -> VehicleResult:
        """This vehicle's record: the core's own figures, the truth, and the NEES of its estimate."""
        tr = self.true_track()
        b = self.core.belief()
        h = np.array(self.history) if self.history else np.zeros((0, 3))
        # Position NEES (2 dof) of the filtered estimate against truth, per keyframe: the fraction inside
        # the 95 % chi-square band [0.0506, 7.378].
        extra: dict[str, Any] = {
            "nees": {
                "keyframes": int(h.shape[0]),
                "mean": float(h[:, 1].mean()) if h.size else float("nan"),
                "inside_95": float(((h[:, 1] >= 0.0506) & (h[:, 1] <= 7.378)).mean()) if h.size else float("nan"),
            }
        }
        if self.truth_trial is not None:
            m = self.truth_trial.metrics()
            extra["truth_trial"] = {
                "fraction_covered": m.fraction_covered,
                "mean_confidence": m.mean_confidence,
                "sigma_m": _TRIAL_TRUTH_SIGMA_M,
            }
        if len(self.cfg.vehicles) > 1:
            extra["acomms"] = self.core.acomms_summary()
        return VehicleResult.from_core(
            self.core.summary(),
            path_length_m=float(np.hypot(np.diff(tr[:, 0]), np.diff(tr[:, 1])).sum()),
            truth=CoverageFigures(fraction_covered=self.truth.fraction_covered(), mean_confidence=self.truth.mean_confidence()),
            final_position_error_m=math.hypot(b.east_m - self.sim.truth.east_m, b.north_m - self.sim.truth.north_m),
            extra=extra,
        )

    def maps(self) -> VehicleMaps:
        """What this vehicle's pictures show."""
        cmap = self.estimator.coverage
        m = cmap.metrics()
        return VehicleMaps(
            name=self.name,
            title=f"{self.cfg.mission.planner} planner",
            polygon=tuple(self.vehicle.polygon),
            cell_m=self.cfg.coverage.cell_m,
            prob_covered=cmap.prob_covered_grid,
            estimate=CoverageFigures(fraction_covered=m.fraction_covered, mean_confidence=m.mean_confidence),
            truth_confidence=self.truth.confidence,
            truth=CoverageFigures(fraction_covered=self.truth.fraction_covered(), mean_confidence=self.truth.mean_confidence()),
            true_track=self.true_track(),
            estimated_track=np.array(self.est_track, dtype=np.float64).reshape(-1, 2),
            planned=self.core.planned_polylines(),
            gps_fixes=np.array(self.fixes, dtype=np.float64).reshape(-1, 2),
        )


class FleetRun:
    """Every vehicle of a mission, in lockstep, with the acoustic channel between them (when on)."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        model = SingleReadingModel.from_config(cfg)
        rngs = vehicle_rngs(cfg)
        self.runs = [VehicleRun(name, cfg, v, model, rngs[name]) for name, v in cfg.vehicles.items()]
        self.by_name = {r.name: r for r in self.runs}
        self.channel: ChannelModel | None = None
        if len(self.runs) > 1 and cfg.channel.comms:
            self.channel = ChannelModel(channel_params(cfg), channel_rng(cfg))
        self.t_s = 0.0
        self.after_end = 0

    @property
    def done(self) -> bool:
        return all(r.done for r in self.runs)

    def step(self) -> None:
        """One keyframe of every vehicle, then the slots that start now and the arrivals now due."""
        for r in self.runs:
            r.step()
        self.t_s = max(r.t_s for r in self.runs)
        if self.channel is None:
            for r in self.runs:
                r.refresh_smoothed()
            return
        positions = {r.name: r.true_position() for r in self.runs}
        for r in self.runs:
            if r.done:
                continue
            slot = r.core.slot_due(r.t_s)
            if slot is None:
                continue
            payload = r.core.make_packet(slot)
            if payload is not None:
                self.channel.transmit(r.name, r.t_s, payload, positions)
        for ev in self.channel.due(self.t_s):
            if ev.fate == "dropped" or ev.arrival_time_s is None:
                continue
            receiver = self.by_name[ev.receiver]
            if receiver.done:
                self.after_end += 1
            else:
                receiver.core.on_arrival(arrival_message(ev))
        for r in self.runs:
            r.refresh_smoothed()

    def traffic(self) -> dict[str, Any] | None:
        """The channel's counters, after the copies still on the water at the end have landed.

        ``arrivals_after_end``: copies (delivered or range-only) that reached a vehicle after its survey ended.
        """
        if self.channel is None:
            return None
        self.after_end += sum(1 for ev in self.channel.due(math.inf) if ev.fate != "dropped")
        return {**self.channel.counters.as_dict(), "arrivals_after_end": self.after_end}

    def result(self, *, history: bool = False) -> MissionResult:
        """The mission's record (call once, at the end: the copies still on the water land first)."""
        vehicles: dict[str, VehicleResult] = {}
        for r in self.runs:
            v = r.result()
            if history:
                more: dict[str, Any] = {"history": r.history_dict(), "gps_fix_times_s": list(r.fix_times)}
                if r.core.coop is not None:
                    more["packets_used_at_s"] = list(r.core.coop.used_at)
                v = dataclasses.replace(v, extra={**v.extra, **more})
            vehicles[r.name] = v
        return MissionResult.for_mission(self.cfg, vehicles, traffic=self.traffic())


def run_fleet(cfg: Config, *, progress: bool = False) -> FleetRun:
    """Run every vehicle of ``cfg`` to the end of its survey (with a progress bar on request)."""
    fleet = FleetRun(cfg)
    bar = None
    if progress:
        from tqdm import tqdm

        # Progress is coverage: the estimated fraction of cells covered, against the completion fraction P1.
        bar = tqdm(total=100, unit="%", desc=f"{cfg.mission.name} coverage", leave=False,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")
    shown_t = -1
    while not fleet.done:
        fleet.step()
        t = fleet.t_s
        if bar is not None and int(t) // 30 != shown_t:
            shown_t = int(t) // 30
            frac = min(r.estimator.coverage.metrics().fraction_covered for r in fleet.runs)
            bar.n = min(100, int(100 * frac / cfg.coverage.p1))
            bar.set_postfix_str(f"sim {t:,.0f} s, covered {frac:.3f}")
    if bar is not None:
        bar.close()
    return fleet


def run_mission(cfg: Config, *, progress: bool = False, history: bool = False) -> dict[str, Any]:
    """Run the mission and return its results as ``result.json`` holds them (a plain dict, for experiments).

    With ``history``, each vehicle's entry also has ``history`` (:meth:`VehicleRun.history_dict`), its GPS
    fix times and, in a team, ``packets_used_at_s`` (times of the teammates' packets it used).
    """
    return run_fleet(cfg, progress=progress).result(history=history).as_dict()
