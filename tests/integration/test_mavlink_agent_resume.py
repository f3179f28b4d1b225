"""A MAVLink agent killed mid-survey and started again takes its pose from its journal, not from the
configured start: after the gap (unmeasured motion, as the autopilot flew on without it) its estimate is
within three of its own sigmas of the truth, with the configured start outside them, and its map is the one it
had. It runs at 10x so that a slow restart on a loaded machine costs fewer mission seconds of drift."""

from __future__ import annotations

import csv
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from fleet.keys import FleetKeys
from fleet.wire.codec import decode
from fleet.wire.messages import Status
from tests.conftest import REPO
from tests.integration.fleet_processes import (
    Recorder,
    endpoint_sets,
    env,
    fleet_argv,
    free_port,
    open_client,
    processes_mentioning,
    router_of,
    started,
    wait_for,
    with_sets,
)

CONFIG = REPO / "configs" / "two_vehicles_mavlink.toml"


def _truth_at(path: Path, t_s: float) -> tuple[float, float]:
    with path.open() as f:
        rows = [r for r in csv.DictReader(f)]
    best = min(rows, key=lambda r: abs(float(r["t_s"]) - t_s))
    return float(best["east_m"]), float(best["north_m"])


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_restarted_mavlink_agent_resumes_from_its_journal_not_from_the_configured_start(tmp_path: Path) -> None:
    sets = [*endpoint_sets("mavresume"), 'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
            'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"', "journal.checkpoint_every_s=60.0"]
    ep = router_of(sets)
    for name in ("auv1", "auv2"):
        sets.append(f'vehicles.{name}.mavlink.endpoint="tcp:127.0.0.1:{free_port()}"')
    out = tmp_path / "up"
    argv = fleet_argv("up", str(CONFIG), "--out", str(out), "--no-dashboard", "--time-scale", "10",
                      "--start-delay", "5", "--timeout", "150", *with_sets(sets))
    log = tmp_path / "up.log"
    start = (70.0, -30.0)  # vehicles.auv1's configured start: where a restart without a journal believed it was

    def far(s: Status) -> bool:
        return bool(np.hypot(s.east_m - start[0], s.north_m - start[1]) > 90.0)

    with started(argv, log, env=env()) as up:
        client = open_client(ep, 30.0, out / "credentials")
        statuses = Recorder()
        client.subscribe(FleetKeys("mavresume").telemetry("auv1", "status"),
                         lambda k, p: statuses.add((time.monotonic(), decode(p, Status))))
        try:
            # Killed on a leg far from its configured start, so that a restart from the start would show.
            assert wait_for(lambda: any(s.t_s > 200 and s.mode == "leg" and far(s) for _, s in statuses.snapshot()),
                            120.0), log.read_text()
            pid = int(re.findall(r"^agent auv1: .*pid (\d+)", log.read_text(), flags=re.M)[-1])
            os.kill(pid, signal.SIGKILL)
            killed = time.monotonic()
            before = [s for w, s in statuses.snapshot() if w <= killed][-1]
            # The resumed agent's estimate once it has its first keyframe after the gap.
            assert wait_for(lambda: any(w > killed and s.t_s > before.t_s + 20 for w, s in statuses.snapshot()), 60.0), \
                (out / "logs" / "agent_auv1.log").read_text()
            after = next(s for w, s in statuses.snapshot() if w > killed and s.t_s > before.t_s + 20)
        finally:
            client.close()
            os.killpg(up.pid, signal.SIGINT)
            up.wait(timeout=60)
    assert wait_for(lambda: not processes_mentioning(str(out)), 20.0)
    text = (out / "logs" / "agent_auv1.log").read_text()
    assert "resumed from its journal" in text
    assert re.search(r"^agent auv1: exited with -9 \(SIGKILL\); restarted \(1 of 3, pid \d+\)$", log.read_text(), re.M)
    e, n = _truth_at(out / "mavsim_auv1.csv", after.t_s)
    err = float(np.hypot(after.east_m - e, after.north_m - n))
    sigma = float(np.sqrt(np.trace(after.cov_xy_m2)))
    truth_from_start = float(np.hypot(e - start[0], n - start[1]))
    sigma_before = float(np.sqrt(np.trace(before.cov_xy_m2)))
    print(f"resumed estimate {err:.1f} m from the truth (sigma {sigma:.1f} m, {sigma_before:.1f} m before the kill at "
          f"t={before.t_s:.0f} s), truth {truth_from_start:.0f} m from the start")
    assert truth_from_start > 60.0
    # A restart from the configured start would put the estimate at the start with a sigma of metres, more than
    # three of its sigmas from the truth. The resumed one must be within three of its own sigmas (the gap's unmeasured
    # motion inflates it to about 20 m), and that sigma small enough that the start lies outside them.
    assert sigma < truth_from_start / 3.0, (sigma, truth_from_start)
    assert err < 3.0 * max(sigma, 1.0), (err, sigma, after.t_s)
    assert after.covered_fraction >= before.covered_fraction - 0.01
