"""A two-vehicle fleet where both agents use MAVLink completes through ``fleet up`` on its own.

``fleet up configs/two_vehicles_mavlink.toml`` (both vehicles ``mavsim = true``), shortened to small
workspaces and moved to free ports on 127.0.0.1, starts the emulator, one ``fleet mavsim`` per vehicle on
that vehicle's endpoint and on the fleet's mission clock, and both agents. The agents' keyframes land on
the TDMA slot starts, so they exchange acoustic packets through the emulator, which ranges them with the
mavsims' truth; ``result.json`` has each vehicle's ground truth from its mavsim's truth log.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.slow  # an end-to-end run of tens of seconds: make test-slow (CI runs it)

CONFIG = REPO / "configs" / "two_vehicles_mavlink.toml"
SCALE = 20.0
SHORT = [
    'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
    'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"',
    "mission.max_duration_s=3000",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_vehicles_on_mavlink_complete_through_fleet_up(tmp_path: Path) -> None:
    overrides = [*SHORT, f'runtime.router_listen="tls/127.0.0.1:{free_port()}"']
    for name in ("auv1", "auv2"):
        overrides.append(f'vehicles.{name}.mavlink.endpoint="tcp:127.0.0.1:{free_port()}"')
    out = tmp_path / "up"
    cmd = [sys.executable, "-m", "commands.cli", "up", str(CONFIG), "--out", str(out), "--no-dashboard",
           "--time-scale", str(SCALE), "--start-delay", "3", "--timeout", "300"]
    for o in overrides:
        cmd += ["--set", o]
    run = subprocess.run(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True,
                         text=True, timeout=360)
    print(run.stdout[-3000:], run.stderr[-3000:])
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.count("(fleet mavsim)") == 2 and "mavsim auv1: system 1, listening on tcpin:" in run.stdout
    result = json.loads((out / "result.json").read_text())
    assert result["distributed"]["missing_vehicles"] == []
    for name, v in result["vehicles"].items():
        stats = v["runtime"]["driver_stats"]
        print(name, v["duration_s"], v["estimate"], v["truth"], v["acomms"], v["final_position_error_m"],
              stats["agent"], stats["link"], v["runtime"]["mavsim"])
        assert v["runtime"]["driver"] == "mavlink"
        assert v["complete"], name
        assert stats["agent"]["targets_confirmed"] > 100 and stats["link"]["losses"] == 0
        # Ground truth from the mavsim's truth log, as the simulator gives it for a sim-driven vehicle.
        assert v["truth"]["fraction_covered"] >= 0.95 and v["truth"]["mean_confidence"] > 0.95
        assert v["runtime"]["mavsim"]["rows"] > 1000 and v["runtime"]["mavsim"]["bad_rows"] == 0
        assert v["final_position_error_m"] < 30.0 and v["path_length_m"] > 500.0  # dead reckoning, ranges, no GPS
        assert (out / f"{name}_truth_coverage.png").exists() and (out / f"{name}_tracks.png").exists()
        # A packet in (nearly) every own slot: one slot in two of 10 s over the survey.
        assert v["acomms"]["sent"] >= 0.8 * v["duration_s"] / 20.0
        assert v["acomms"]["received"] > 0
    traffic = result["traffic"]
    # Every packet an agent sent is on the water, refused by the channel (outside its slot, say), or refused
    # at the agent (no router to take it at that moment, or a slot long past): each in exactly one place.
    acc = traffic["accounting"]
    assert acc["balanced"] is True, acc
    for name, v in result["vehicles"].items():
        row = acc["by_sender"][name]
        assert row["attempted"] == v["acomms"]["sent"], (name, row, v["acomms"])
        assert row["unreported"] == 0, (name, row)
    assert traffic["delivered"] > 0.5 * traffic["sent"]
    assert traffic["delivered"] + traffic["range_only"] + traffic["partial"] + sum(traffic["dropped"].values()) \
        + traffic["pending"] == traffic["sent"]
