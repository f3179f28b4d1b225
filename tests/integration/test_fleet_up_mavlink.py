"""A two-vehicle fleet where both agents use MAVLink completes through ``fleet up``.

One ``fleet mavsim`` per vehicle (started by the test: the launcher starts only the project's own
processes) listens on a free TCP port on 127.0.0.1; ``fleet up configs/two_vehicles_mavlink.toml`` runs the
emulator and both agents, shortened to small workspaces, at the mavsims' time scale.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

from tests.conftest import REPO
from tests.integration.mavlink_survey import process

CONFIG = REPO / "configs" / "two_vehicles_mavlink.toml"
SCALE = 20.0
SHORT = [
    'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
    'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"',
    "mission.max_duration_s=3000",
    # 1 wall second at 20x: the heartbeat watchdog counts mission seconds, and four busy processes share
    # two cores here.
    "vehicles.auv1.mavlink.heartbeat_timeout_s=20.0",
    "vehicles.auv2.mavlink.heartbeat_timeout_s=20.0",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_vehicles_on_mavlink_complete_through_fleet_up(tmp_path: Path) -> None:
    overrides = [*SHORT, f'runtime.router_listen="tcp/127.0.0.1:{free_port()}"']
    with ExitStack() as stack:
        for i, name in enumerate(("auv1", "auv2")):
            args = [sys.executable, "-m", "fleet.mavsim", "--config", str(CONFIG), "--vehicle", name,
                    "--listen", "tcp:127.0.0.1:0", "--time-scale", str(SCALE), "--system-id", str(i + 1)]
            for o in SHORT:
                args += ["--set", o]
            lines: list[str] = []
            stack.enter_context(process(args, first_line=lines.append))
            m = re.search(r"listening on tcpin:127\.0\.0\.1:(\d+)", lines[0])
            assert m, lines
            overrides.append(f'vehicles.{name}.mavlink.endpoint="tcp:127.0.0.1:{m.group(1)}"')
        cmd = [sys.executable, "-m", "fleet.cli", "up", str(CONFIG), "--out", str(tmp_path / "up"), "--no-dashboard",
               "--time-scale", str(SCALE), "--start-delay", "2", "--timeout", "300"]
        for o in overrides:
            cmd += ["--set", o]
        run = subprocess.run(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True,
                             text=True, timeout=360)
    print(run.stdout[-3000:], run.stderr[-3000:])
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads((tmp_path / "up" / "result.json").read_text())
    assert result["distributed"]["missing_vehicles"] == []
    for name, v in result["vehicles"].items():
        stats = v["runtime"]["driver_stats"]
        print(name, v["duration_s"], v["estimate"], stats["agent"], stats["link"])
        assert v["runtime"]["driver"] == "mavlink"
        assert v["complete"], name
        assert stats["agent"]["targets_confirmed"] > 100 and stats["link"]["losses"] == 0
