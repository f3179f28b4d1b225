"""Helpers for surveys flown by a :class:`VehicleCore` through :class:`MavlinkVehicleDriver` against a
``fleet mavsim`` process over UDP on 127.0.0.1, with the ground truth from mavsim's truth log."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fleet.clock import ScaledClock
from fleet.config import Config, load_config
from tests.conftest import REPO
from vehicle_agent.agent_core import VehicleCore
from vehicle_agent.beliefs import wrap_angle
from vehicle_agent.drivers.mavlink.driver import MavlinkVehicleDriver
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.truth_coverage import TruthCoverage

CONFIG = REPO / "configs" / "single_auv.toml"
# A 60 m x 100 m workspace: a survey of about 850 simulated seconds.
SHORT = [
    'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
    "mission.max_duration_s=3000",
]


def mavsim_args(cfg_path: Path, overrides: Sequence[str], *, port: int, scale: float, state: Path,
                truth_log: Path, seed: int, extra: Sequence[str] = ()) -> list[str]:
    args = [sys.executable, "-m", "simulation.mavsim_process", "--config", str(cfg_path), "--vehicle", "auv1",
            "--listen", "none", "--send-to", f"udpout:127.0.0.1:{port}", "--time-scale", str(scale),
            "--state-file", str(state), "--truth-log", str(truth_log), "--seed", str(seed), *extra]
    for o in overrides:
        args += ["--set", o]
    return args


@contextmanager
def process(args: Sequence[str], *, first_line: Callable[[str], object] | None = None) -> Iterator[subprocess.Popen[str]]:
    """A child process, killed on exit; its first line of output must arrive (it started) and is passed
    to ``first_line``."""
    proc = subprocess.Popen(list(args), cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"{args[2:4]} did not start: {proc.stderr.read() if proc.stderr else ''}")
        if first_line is not None:
            first_line(line)
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


@dataclass
class SurveyLog:
    """What the loop saw: per keyframe (start, end, recording), link events, link-down polls, and the keyframes
    the driver said the map may not be credited from (``SensorFrame.recording`` False: over a long hole)."""

    intervals: list[tuple[float, float, bool]] = field(default_factory=list)
    uncredited: list[tuple[float, float]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    offsets_s: list[float] = field(default_factory=list)  # agent - boot time, one per autopilot boot
    polls_down: int = 0
    commands: int = 0


def model_of(cfg: Config) -> SingleReadingModel:
    return SingleReadingModel.from_config(cfg)


def fly(drv: MavlinkVehicleDriver, core: VehicleCore, log: SurveyLog, *, wall_timeout_s: float,
        on_frame: Callable[[float], None] | None = None) -> None:
    """The agent's loop until the core is done: command, poll, feed the frames. ``on_frame(t_s)`` after
    each frame (the test's hook for faults)."""
    deadline = time.monotonic() + wall_timeout_s
    out = core.command()
    while out is not None:
        if time.monotonic() > deadline:
            raise AssertionError(f"survey not finished at t={core.t_s:.0f} s; stats {drv.stats()}")
        drv.command(out)
        log.commands += 1
        p = drv.poll(0.5)
        log.events += [(drv.clock.now_s(), e) for e in p.events]
        if not p.link_up:
            log.polls_down += 1
        for f in p.frames:
            core.on_frame(f)
            log.intervals.append((f.t_s - f.dt_s, f.t_s, out.recording))
            if f.recording is False:
                log.uncredited.append((f.t_s - f.dt_s, f.t_s))
            if on_frame is not None:
                on_frame(f.t_s)
        off = drv.driver.clock_offset_s()
        if off is not None and (not log.offsets_s or any(e.startswith("reboot") for e in p.events)):
            log.offsets_s.append(off)
        elif off is not None:
            log.offsets_s[-1] = off
        if p.frames:
            out = core.command()
    drv.finish()


def read_truth(path: Path, offsets_s: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Truth (agent time, [east, north, yaw]) from mavsim's log; each boot's clock offset maps it."""
    rows = list(csv.DictReader(path.open()))
    times, states = [], []
    boot, last_boot = 0, -math.inf
    for r in rows:
        b = float(r["boot_s"])
        if b < last_boot - 1.0:
            boot += 1
        last_boot = b
        if boot >= len(offsets_s):
            break
        times.append(b + offsets_s[boot])
        states.append((float(r["east_m"]), float(r["north_m"]), float(r["yaw_rad"])))
    return np.array(times), np.array(states)


def true_path_m(truth_log: Path) -> float:
    """Length of the true track (m)."""
    rows = list(csv.DictReader(truth_log.open()))
    xy = np.array([(float(r["east_m"]), float(r["north_m"])) for r in rows])
    return float(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])).sum())


def truth_coverage(cfg: Config, core: VehicleCore, log: SurveyLog, truth_log: Path) -> TruthCoverage:
    """The ground-truth map: the true track through the sensor curve over the keyframes that recorded."""
    t, s = read_truth(truth_log, log.offsets_s)
    tc = TruthCoverage(model_of(cfg).curve, core.workspace, cfg.coverage.w_th)

    def at(tq: float) -> tuple[float, float, float]:
        i = int(np.clip(np.searchsorted(t, tq), 1, len(t) - 1))
        a = (tq - t[i - 1]) / max(t[i] - t[i - 1], 1e-9)
        a = min(max(a, 0.0), 1.0)
        e = s[i - 1, 0] + a * (s[i, 0] - s[i - 1, 0])
        n = s[i - 1, 1] + a * (s[i, 1] - s[i - 1, 1])
        y = s[i - 1, 2] + a * wrap_angle(s[i, 2] - s[i - 1, 2])
        return float(e), float(n), float(y)

    for t0, t1, rec in log.intervals:
        if rec:
            tc.record_segment(*at(t0), *at(t1))
    return tc


def survey_config(overrides: Sequence[str]) -> tuple[Path, list[str], Config]:
    ov = [*SHORT, *overrides]
    return CONFIG, ov, load_config(CONFIG, ov)


def start_driver(cfg: Config, scale: float, epoch_wall_s: float | None = None) -> MavlinkVehicleDriver:
    """The agent's driver on its own clock: mission time 0 at ``epoch_wall_s`` (now by default); give
    mavsim the same ``--epoch`` to share mission time, as ``fleet up`` does."""
    drv = MavlinkVehicleDriver("auv1", cfg, ScaledClock(scale, epoch_wall_s))
    drv.start()
    return drv
