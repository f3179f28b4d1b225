"""Fuzz: over 10 MB of random bytes and mutated MAVLink (a simulated autopilot's real telemetry with
corrupted fields, bit flips, truncations, insertions, duplications, other systems' messages) sent over UDP
on 127.0.0.1 into the agent driver's port, while its owner polls and commands it.

No crash (no reader error), every keyframe handed out is finite and the chain is consecutive, and the bad
input is counted by reason in ``stats()``.
"""

from __future__ import annotations

import itertools
import math
import socket
import time

import numpy as np
import pytest

from fleet.clock import SimClock
from fleet.config import load_config
from fleet.rejections import RejectionCounter
from tests.conftest import REPO
from tests.unit.vehicle_agent.drivers.test_mavlink_driver import _mutated_stream
from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.drivers.mavlink.driver import MavlinkVehicleDriver
from vehicle_agent.guidance import GuidanceOutput

pytestmark = pytest.mark.slow  # an end-to-end run of tens of seconds: make test-slow (CI runs it)

RANDOM_BYTES = 5_000_000
MUTATED_BYTES = 5_500_000
RATE_BPS = 2_000_000  # paced, so that the loopback socket's buffer is not what drops the input


def test_fuzz_into_the_agent_drivers_port() -> None:
    rng = np.random.default_rng(77)
    data = rng.integers(0, 256, RANDOM_BYTES, dtype=np.uint8).tobytes()
    mutated, frames_in = _mutated_stream(rng, MUTATED_BYTES)
    cfg = load_config(REPO / "configs" / "single_auv.toml", ['vehicles.auv1.mavlink.endpoint="udpin:127.0.0.1:0"',
                                                            "vehicles.auv1.mavlink.queue_size=100000"])
    clock = SimClock()
    drv = MavlinkVehicleDriver("auv1", cfg, clock, rejections=RejectionCounter("fuzz", strict=False))
    frames: list[SensorFrame] = []
    events: list[str] = []
    out = GuidanceOutput(t_s=0.0, yaw_rad=0.3, speed_mps=1.0, surface=False, recording=True, phase="leg",
                         leg_index=0, pass_ended=False, along_track_m=0.0, cross_track_m=0.0)
    sent = 0
    t0 = time.monotonic()
    with drv, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        port = drv.local_port
        assert port
        # The agent's clock runs with the autopilot's: half the mutated frames are telemetry, about 8 a 0.2 s step.
        for stream, s_per_byte in ((data, 0.002 / 40), (mutated, 0.5 * frames_in / 8 * 0.2 / len(mutated))):
            pos = 0
            while pos < len(stream):
                n = int(rng.integers(1, 4096))
                tx.sendto(stream[pos:pos + n], ("127.0.0.1", port))
                pos += n
                sent += n
                clock.advance_to(clock.now_s() + s_per_byte * n)
                ahead = t0 + sent / RATE_BPS - time.monotonic()
                if ahead > 0:
                    p = drv.poll(min(ahead, 0.01))
                    frames += p.frames
                    events += p.events
                    drv.command(out)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            p = drv.poll(0.05)
            frames += p.frames
            events += p.events
        stats = drv.stats()
    assert sent >= 10_000_000
    for f in frames:
        values = [f.t_s, f.dt_s, *f.dvl_body_mps, f.compass_heading_rad, f.depth_m]
        if f.gps is not None:
            values += [f.gps.east_m, f.gps.north_m, f.gps.sigma_m]
        assert all(math.isfinite(v) for v in values) and f.dt_s > 0
    for a, b in itertools.pairwise(frames):
        assert b.t_s - b.dt_s == a.t_s or abs(b.t_s - b.dt_s - a.t_s) < 1e-6
    rejected, driver = stats["rejected"], stats["driver"]
    print(f"\nfuzz into the agent driver: {sent} bytes sent ({len(data)} random, {len(mutated)} from {frames_in} "
          f"mutated frames); {driver.get('messages', 0)} messages parsed; {len(frames)} keyframes; "
          f"{len(events)} link events; rejected {sum(rejected.values())}: {rejected}; ignored {stats['ignored']}; "
          f"agent {stats['agent']}; driver {driver}; link {stats['link']}")
    assert driver.get("reader_errors", 0) == 0
    assert rejected["bad_frame"] > 10_000 and rejected["other_system"] > 100 and rejected["nonfinite"] > 100
    assert len(frames) > 50 and stats["agent"]["frames"] == len(frames)
