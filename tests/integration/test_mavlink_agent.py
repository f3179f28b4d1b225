"""A vehicle's core flown through :class:`MavlinkVehicleDriver` against ``fleet mavsim`` over UDP on 127.0.0.1.

* The survey completes, and its ground-truth coverage (mavsim's true track through the sensor curve)
  matches the in-process sim runner's over a few seeds.
* Killing mavsim for 30 simulated seconds: the driver reports the loss after its heartbeat timeout (wall
  seconds, whatever the time scale) and sends nothing, the core keeps its map, and the survey finishes
  after the restarted (rebooted) autopilot comes back.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from pathlib import Path
from typing import Any

import pytest

from fleet.config import Config
from simulation.runner import run_mission
from tests.integration.mavlink_survey import (
    SurveyLog,
    fly,
    mavsim_args,
    model_of,
    process,
    start_driver,
    survey_config,
    true_path_m,
    truth_coverage,
)
from vehicle_agent.agent_core import VehicleCore

pytestmark = pytest.mark.slow  # an end-to-end run of tens of seconds: make test-slow (CI runs it)

# Simulated seconds per wall second, mavsim and agent clock alike. The agent's loop must keep up with the
# autopilot for the path to be the sim runner's: on a slow 2-core machine at 20x, seed 1 sent 847
# setpoints for 884 keyframes and flew 825 m; at 10x, 834 for 844 and 792 m (sim runner: 761-794 m).
SCALE = 10.0
# The link-loss survey: 30 simulated seconds down are 3 wall s at 10x, three times its heartbeat timeout.
LOSS_SCALE = 10.0
LOSS_TIMEOUT_S = 1.0  # wall s
SEEDS = (1, 2, 3, 4, 5, 6, 7, 8)  # enough seeds to see the spread of the path (a completion leg or not)
DRIVER = ["vehicles.auv1.mavlink.endpoint=\"udpin:127.0.0.1:0\"", "vehicles.auv1.mavlink.queue_size=200000"]


def sim_runner(overrides: list[str]) -> list[dict[str, float]]:
    """The in-process sim runner's truth figures and path length, per seed."""
    out = []
    for seed in SEEDS:
        _, _, cfg = survey_config([*overrides, f"mission.seed={seed}"])
        res = run_mission(cfg)["vehicles"]["auv1"]
        assert res["complete"]
        out.append({**res["truth"], "path_length_m": res["path_length_m"]})
    return out


def spread(values: list[float]) -> tuple[float, float, float]:
    return min(values), statistics.fmean(values), max(values)


def fly_survey(tmp_path: Path, seed: int, extra: list[str]) -> tuple[Config, VehicleCore, SurveyLog, Path, dict[str, Any]]:
    """One survey against a fresh mavsim; (config, core, log, truth log, driver stats)."""
    path, overrides, cfg = survey_config([*DRIVER, f"mission.seed={seed}", *extra])
    state, truth_log = tmp_path / "auv1.state.json", tmp_path / "auv1.truth.csv"
    log = SurveyLog()
    # Agent and autopilot share mission time 0 a little ahead, as under ``fleet up``: the survey starts
    # with the vehicle's first keyframe, not with the time the autopilot took to start (which the
    # estimator would rightly count as motion it did not measure).
    epoch = time.time() + 2.0
    with start_driver(cfg, SCALE, epoch) as drv:
        port = drv.local_port
        assert port
        with process(mavsim_args(path, overrides, port=port, scale=SCALE, state=state, truth_log=truth_log,
                                 seed=seed, extra=["--epoch", repr(epoch)])):
            core = VehicleCore("auv1", cfg, model_of(cfg), initial_heading_rad=drv.wait_ready(20.0))
            fly(drv, core, log, wall_timeout_s=240.0)
            stats = drv.stats()
    return cfg, core, log, truth_log, stats


def test_survey_over_mavlink_matches_the_sim_runner(tmp_path: Path) -> None:
    cfg, core, log, truth_log, stats = fly_survey(tmp_path, 1, [])
    summary = core.summary()
    truth = truth_coverage(cfg, core, log, truth_log)
    path_m = true_path_m(truth_log)
    ref = sim_runner(DRIVER)
    f_lo, _, f_hi = spread([r["fraction_covered"] for r in ref])
    c_lo, _, c_hi = spread([r["mean_confidence"] for r in ref])
    p_lo, _, p_hi = spread([r["path_length_m"] for r in ref])
    print(f"\nmavlink seed 1: truth covered {truth.fraction_covered():.4f}, mean conf {truth.mean_confidence():.4f}, "
          f"path {path_m:.0f} m, {summary['duration_s']:.0f} s, estimate {summary['estimate']}, "
          f"gps {summary['gps_fixes']}; sim runner seeds {SEEDS}: covered {f_lo:.4f}..{f_hi:.4f}, "
          f"mean conf {c_lo:.4f}..{c_hi:.4f}, path {p_lo:.0f}..{p_hi:.0f} m; agent {stats['agent']}; "
          f"link {stats['link']}; rejected {stats['rejected']}")
    assert summary["complete"]
    assert stats["link"]["losses"] == 0 and stats["rejected"] == {}
    assert stats["agent"].get("dvl_gap_frames", 0) == 0  # an undisturbed link, like the sim runner's
    assert log.uncredited == []
    assert stats["agent"]["targets_confirmed"] >= 0.9 * stats["agent"]["targets_sent"]
    # Within the noise of the seeds (their range, widened by half of it and a small floor).
    for value, lo, hi, floor in ((truth.fraction_covered(), f_lo, f_hi, 0.005),
                                 (truth.mean_confidence(), c_lo, c_hi, 0.002),
                                 (path_m, p_lo, p_hi, 0.05 * p_hi)):
        margin = max(0.5 * (hi - lo), floor)
        assert lo - margin <= value <= hi + margin, (value, lo, hi)


def test_survey_over_mavlink_with_mission_uploads(tmp_path: Path) -> None:
    cfg, core, log, truth_log, stats = fly_survey(tmp_path, 2, ['vehicles.auv1.mavlink.guidance="mission"'])
    truth = truth_coverage(cfg, core, log, truth_log)
    print(f"\nmission guidance: truth covered {truth.fraction_covered():.4f}; agent {stats['agent']}")
    assert core.summary()["complete"]
    agent = stats["agent"]
    assert agent["missions_accepted"] >= 10 and agent["missions_accepted"] >= 0.9 * agent["missions_sent"]
    assert truth.fraction_covered() >= 0.95


def test_link_loss_for_30_simulated_seconds(tmp_path: Path) -> None:
    path, overrides, cfg = survey_config([*DRIVER, "mission.seed=3",
                                          f"vehicles.auv1.mavlink.heartbeat_timeout_s={LOSS_TIMEOUT_S}"])
    state, truth_log = tmp_path / "auv1.state.json", tmp_path / "auv1.truth.csv"
    log = SurveyLog()
    down_s = 30.0
    seen: dict[str, float] = {}
    with start_driver(cfg, LOSS_SCALE) as drv, contextlib.ExitStack() as stack:
        port = drv.local_port
        assert port
        args = mavsim_args(path, overrides, port=port, scale=LOSS_SCALE, state=state, truth_log=truth_log, seed=3)
        first = stack.enter_context(process(args))
        core = VehicleCore("auv1", cfg, model_of(cfg), initial_heading_rad=drv.wait_ready(20.0))

        def fault(t_s: float) -> None:
            # Mid-survey: kill the autopilot, watch the agent while it is gone, then restart it.
            if "killed" in seen or t_s < 300.0:
                return
            first.kill()
            first.wait(timeout=10)
            t_kill = seen["killed"] = drv.clock.now_s()
            while "lost" not in seen:  # what was in flight arrives, then the watchdog fires
                p = drv.poll(0.05)
                log.events += [(drv.clock.now_s(), e) for e in p.events]
                for f in p.frames:
                    assert f.t_s <= t_kill + 0.5
                    core.on_frame(f)
                    log.intervals.append((f.t_s - f.dt_s, f.t_s, False))
                if not p.link_up and any(e.startswith("lost") for e in p.events):
                    seen["lost"] = drv.clock.now_s()
                assert drv.clock.now_s() < t_kill + 3 * LOSS_TIMEOUT_S * LOSS_SCALE, "the loss was not reported"
            seen["covered_before"] = core.coverage.metrics().fraction_covered
            while drv.clock.now_s() < t_kill + down_s:
                p = drv.poll(0.05)
                assert not p.frames and not p.link_up
                out = core.command()
                assert out is not None
                drv.command(out)  # not sent: the link is down
            seen["covered_during"] = core.coverage.metrics().fraction_covered
            seen["suppressed"] = drv.stats()["agent"].get("guidance_suppressed", 0)
            stack.enter_context(process(args))

        fly(drv, core, log, wall_timeout_s=400.0, on_frame=fault)
        stats = drv.stats()
    summary = core.summary()
    kinds = [e.split(":")[0] for _, e in log.events]
    print(f"\nlink loss: {seen}; events {log.events}; estimate {summary['estimate']}, {summary['duration_s']:.0f} s; "
          f"agent {stats['agent']}; link {stats['link']}")
    # The heartbeat timeout in wall seconds (less the heartbeat period, 1 simulated s, before the kill; plus
    # the reader's check interval and a loaded machine's slack), whatever the time scale.
    lost_after_wall_s = (seen["lost"] - seen["killed"]) / LOSS_SCALE
    assert LOSS_TIMEOUT_S - 1.0 / LOSS_SCALE - 0.05 <= lost_after_wall_s <= LOSS_TIMEOUT_S + 0.5
    assert seen["covered_during"] == seen["covered_before"]  # the map is kept
    assert seen["suppressed"] > 0
    assert "recovered" in kinds and "reboot" in kinds and kinds.index("lost") < kinds.index("recovered")
    assert stats["link"]["losses"] == 1 and stats["agent"]["dvl_gap_frames"] >= 1
    # The keyframes stretched over a long hole (their path unknown) are not credited to the map: the one over
    # the outage, and the first one, back to mission time 0 (this autopilot started after the agent's clock).
    assert len(log.uncredited) == stats["agent"]["dvl_gap_frames"]
    outage = [(a, b) for a, b in log.uncredited if a > 0.0]
    assert len(outage) == 1 and outage[0][0] <= seen["killed"] + 1.0 and outage[0][1] >= seen["killed"] + down_s, \
        log.uncredited
    assert summary["complete"] and summary["duration_s"] > seen["killed"] + down_s
    truth = truth_coverage(cfg, core, log, truth_log)
    print(f"link loss: truth covered {truth.fraction_covered():.4f}")
    assert truth.fraction_covered() >= 0.95
