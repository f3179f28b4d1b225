"""The MAVLink driver against `fleet mavsim` in its own process, over real TCP and UDP sockets on 127.0.0.1.

Heartbeats and telemetry arrive and are finite; GUIDED with a position target moves the simulated vehicle
toward it; a mission upload is acked; killing mavsim makes the driver report the link lost within the
watchdog time, and restarting it (a rebooted autopilot: its boot clock restarts) recovers the link.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from fleet.clock import ScaledClock
from fleet.mavlink.config import MavlinkDriverConfig
from tests.conftest import REPO
from vehicle_agent.drivers.mavlink.commands import MissionWaypoint
from vehicle_agent.drivers.mavlink.decode import GlobalPosition, Heartbeat
from vehicle_agent.drivers.mavlink.keyframes import Keyframe
from vehicle_agent.drivers.mavlink.link import LinkEvent, MavlinkLink

CONFIG = REPO / "configs" / "single_auv.toml"
SCALE = 5.0  # simulated seconds per wall second, for mavsim and the agent's clock alike
HEARTBEAT_TIMEOUT_S = 3.0  # wall seconds (the default), whatever the time scale


@contextmanager
def mavsim(*args: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """Start ``python -m simulation.mavsim_process`` and yield it with its first line (where it listens or sends)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "simulation.mavsim_process", "--config", str(CONFIG), "--vehicle", "auv1",
         "--time-scale", str(SCALE), *args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"mavsim did not start: {proc.stderr.read() if proc.stderr else ''}")
        yield proc, line
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


@dataclass
class Log:
    keyframes: list[Keyframe] = field(default_factory=list)
    events: list[LinkEvent] = field(default_factory=list)
    positions: list[GlobalPosition] = field(default_factory=list)
    heartbeats: list[Heartbeat] = field(default_factory=list)


def pump(drv: MavlinkLink, log: Log, until: Callable[[], bool], *, timeout_s: float, what: str) -> None:
    """Poll the driver into ``log`` until ``until()`` holds; fail after ``timeout_s`` wall seconds."""
    deadline = time.monotonic() + timeout_s
    while not until():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; events {[e.kind for e in log.events]}, "
                                 f"stats {drv.stats()}")
        u = drv.poll(0.05)
        log.keyframes += u.keyframes
        log.events += u.events
        log.positions += [r for r in u.readings if isinstance(r, GlobalPosition)]
        log.heartbeats += [r for r in u.readings if isinstance(r, Heartbeat)]


def assert_finite(keyframes: list[Keyframe]) -> None:
    for kf in keyframes:
        f = kf.frame
        values = [f.t_s, f.dt_s, *f.dvl_body_mps, f.compass_heading_rad, f.depth_m]
        if f.gps is not None:
            values += [f.gps.east_m, f.gps.north_m]
        assert all(math.isfinite(v) for v in values), kf


def exercise_link(drv: MavlinkLink, log: Log) -> None:
    """Telemetry, GUIDED to a position target, and a mission upload."""
    pump(drv, log, lambda: drv.link_up and len(log.keyframes) >= 5 and bool(log.positions), timeout_s=15,
         what="heartbeats and keyframes")
    assert log.events[0].kind == "connected"
    assert_finite(log.keyframes)
    assert all(kf.frame.dt_s == pytest.approx(1.0, abs=0.15) for kf in log.keyframes[1:])
    vehicle = drv.vehicle
    assert vehicle is not None and vehicle.vehicle_type == 12 and vehicle.autopilot == 3 and vehicle.mode == "MANUAL"

    assert drv.set_mode("GUIDED") and drv.arm(True)
    pump(drv, log, lambda: drv.vehicle is not None and drv.vehicle.mode == "GUIDED" and drv.vehicle.armed,
         timeout_s=5, what="GUIDED and armed")
    start = log.positions[-1]
    target = (start.east_m + 40.0, start.north_m - 30.0)
    assert drv.send_position_target(target[0], target[1], 5.0)
    pump(drv, log, lambda: drv.target_status == "accepted", timeout_s=5, what="the target's confirmation")

    def dist() -> float:
        p = log.positions[-1]
        return math.hypot(p.east_m - target[0], p.north_m - target[1])

    d0 = dist()
    pump(drv, log, lambda: dist() < d0 - 15.0, timeout_s=15, what="the vehicle moving toward the target")
    assert log.positions[-1].depth_m > 0.5  # diving toward the target depth

    waypoints = [MissionWaypoint(target[0], target[1], 5.0), MissionWaypoint(target[0] + 50.0, target[1], 5.0)]
    assert drv.upload_mission(waypoints, timeout_s=10.0) == "accepted"
    assert_finite(log.keyframes)


def kill_and_restart(drv: MavlinkLink, log: Log, proc: subprocess.Popen[str], restart: Callable[[], object]) -> None:
    """Kill mavsim: lost within the watchdog time. Restart it: recovered, and the reboot is reported."""
    proc.kill()
    proc.wait(timeout=10)
    t_kill = drv.clock.now_s()
    n_events = len(log.events)
    pump(drv, log, lambda: any(e.kind == "lost" for e in log.events[n_events:]), timeout_s=10, what="link lost")
    lost = next(e for e in log.events[n_events:] if e.kind == "lost")
    # The watchdog counts wall seconds: the timeout (less one heartbeat period, 1 simulated s, before the
    # kill), plus the reader's check interval; the event is stamped on the agent's (mission) clock.
    lost_after_wall_s = (lost.t_s - t_kill) / SCALE
    assert HEARTBEAT_TIMEOUT_S - 1.0 / SCALE - 0.05 <= lost_after_wall_s <= HEARTBEAT_TIMEOUT_S + 0.6
    assert not drv.send_position_target(0.0, 0.0, 5.0)  # no guidance while the link is lost
    n_frames = len(log.keyframes)
    restart()
    pump(drv, log, lambda: {"recovered", "reboot"} <= {e.kind for e in log.events[n_events:]}
         and len(log.keyframes) >= n_frames + 3, timeout_s=20, what="recovered, reboot and keyframes")
    kinds = [e.kind for e in log.events[n_events:]]
    assert kinds.index("lost") < kinds.index("recovered")
    assert_finite(log.keyframes)
    # The autopilot came back disarmed in its default mode; the vehicle kept existing (the state file).
    pump(drv, log, lambda: drv.vehicle is not None and drv.vehicle.mode == "MANUAL", timeout_s=5, what="MANUAL")
    assert math.hypot(log.positions[-1].east_m - log.positions[-2].east_m,
                      log.positions[-1].north_m - log.positions[-2].north_m) < 5.0
    assert drv.stats()["link"]["losses"] == 1 and drv.stats()["rejected"] == {}


def test_driver_and_mavsim_over_tcp(tmp_path: Path) -> None:
    state = tmp_path / "auv1.state.json"
    with mavsim("--listen", "tcp:127.0.0.1:0", "--state-file", str(state)) as (proc, line):
        m = re.search(r"listening on tcpin:127\.0\.0\.1:(\d+)", line)
        assert m, line
        port = int(m.group(1))
        cfg = MavlinkDriverConfig(endpoint=f"tcp:127.0.0.1:{port}", heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S)
        log = Log()
        with MavlinkLink(cfg, clock=ScaledClock(SCALE), keyframe_s=1.0, gps_sigma_m=1.7) as drv:
            exercise_link(drv, log)
            with ExitStack() as later:
                kill_and_restart(drv, log, proc, lambda: later.enter_context(
                    mavsim("--listen", f"tcp:127.0.0.1:{port}", "--state-file", str(state))))


def test_driver_and_mavsim_over_udp(tmp_path: Path) -> None:
    state = tmp_path / "auv1.state.json"
    cfg = MavlinkDriverConfig(endpoint="udpin:127.0.0.1:0", heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S)
    log = Log()
    with MavlinkLink(cfg, clock=ScaledClock(SCALE), keyframe_s=1.0, gps_sigma_m=1.7) as drv:
        port = drv.local_port
        assert port
        args = ("--listen", "none", "--send-to", f"udpout:127.0.0.1:{port}", "--state-file", str(state))
        with mavsim(*args) as (proc, line):
            assert f"sending to udpout:127.0.0.1:{port}" in line
            exercise_link(drv, log)
            with ExitStack() as later:
                kill_and_restart(drv, log, proc, lambda: later.enter_context(mavsim(*args)))
