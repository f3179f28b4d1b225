"""The container files, tested as far as possible without a container engine.

``compose.yaml`` is read with a small reader of the YAML subset it uses (block mappings, block lists of
scalars, flow lists of quoted strings); every service's command must be a ``fleet`` subcommand that starts
(``--help`` exits 0), the agents must be the vehicles of the mounted config, and the emulator starts from
the environment alone and stops cleanly on SIGINT.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest

from commands.cli import _MODULES
from fleet.config import load_config
from tests.conftest import REPO
from tests.integration.fleet_processes import env, fleet_argv, free_port, make_credentials, started, wait_for


def _scalar(text: str) -> Any:
    text = text.strip()
    if text.startswith("["):
        return json.loads(text)
    if text.startswith('"'):
        return json.loads(text)
    return text


def read_compose_subset(text: str) -> dict[str, Any]:
    """Block mappings and lists of the YAML subset compose.yaml uses (no anchors, no multi-line scalars)."""
    root: dict[str, Any] = {}
    stack: list[tuple[int, Any]] = [(-1, root)]
    pending: tuple[int, dict[str, Any], str] | None = None
    for raw in text.splitlines():
        line = raw.split(" #")[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        body = line.strip()
        if pending is not None:  # the value of "key:" is a block: a list or a mapping, by its first line
            p_indent, p_parent, p_key = pending
            assert indent > p_indent, raw
            p_parent[p_key] = [] if body.startswith("- ") else {}
            stack.append((p_indent, p_parent[p_key]))
            pending = None
        while stack and indent <= stack[-1][0]:
            stack.pop()
        container = stack[-1][1]
        if body.startswith("- "):
            assert isinstance(container, list), raw
            container.append(_scalar(body[2:]))
            continue
        m = re.match(r"^([A-Za-z0-9_.-]+):(?:\s+(.*))?$", body)
        assert m is not None and isinstance(container, dict), raw
        key, value = m.group(1), m.group(2)
        if value is None:
            pending = (indent, container, key)
        else:
            container[key] = _scalar(value)
    return root


COMPOSE = read_compose_subset((REPO / "compose.yaml").read_text())
SERVICES: dict[str, Any] = COMPOSE["services"]


def test_compose_names_one_agent_per_vehicle_and_every_piece() -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml")
    agents = {s["environment"]["FLEET_VEHICLE"] for s in SERVICES.values() if s["command"][0] == "agent"}
    assert agents == set(cfg.vehicles)
    assert {s["command"][0] for s in SERVICES.values()} == {"emulator", "agent", "sim", "dashboard"}
    for name, s in SERVICES.items():
        assert s["build"]["dockerfile"] == "Containerfile" and (REPO / "Containerfile").exists(), name
        assert s["environment"]["FLEET_ROUTER"] == "tls/emulator:7447", name
        assert s["environment"]["FLEET_CREDENTIALS"] == "/credentials", name
        assert any(v.endswith(":/credentials:ro") for v in s["volumes"]), name  # read-only
        mission = s["environment"]["FLEET_CONFIG"].replace("${FLEET_MISSION:-two_vehicles.toml}", "two_vehicles.toml")
        host_dir = s["volumes"][0].split(":/config")[0].replace("${FLEET_CONFIG_DIR:-./configs}", "configs")
        assert mission.startswith("/config/") and (REPO / host_dir / mission.removeprefix("/config/")).exists()
    assert "7447:7447" in SERVICES["emulator"]["ports"]
    assert 'ENTRYPOINT ["fleet"]' in (REPO / "Containerfile").read_text()


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_every_compose_command_is_a_fleet_subcommand_that_starts(service: str) -> None:
    cmd = SERVICES[service]["command"]
    assert cmd[0] in _MODULES, cmd
    proc = subprocess.run(fleet_argv(cmd[0], "--help"), capture_output=True, text=True, timeout=60, env=env(), cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    for option in cmd[1:]:
        if option.startswith("--"):
            assert option in proc.stdout, (service, option)


@pytest.mark.timeout(60)
def test_the_emulator_starts_from_the_environment_alone(tmp_path: Path) -> None:
    cmd = SERVICES["emulator"]["command"]
    port = free_port()
    argv = [c.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}") for c in cmd]
    creds = make_credentials(tmp_path / "credentials")
    e = env(FLEET_CONFIG=str(REPO / "configs" / "two_vehicles.toml"), FLEET_OUT=str(tmp_path / "out"), FLEET_EPOCH="",
            FLEET_CREDENTIALS=str(creds))
    log = tmp_path / "emulator.log"
    with started(fleet_argv(*argv), log, env=e) as proc:
        assert wait_for(lambda: "emulator: router on" in log.read_text(), 30.0), log.read_text()
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=20) == 0, log.read_text()
    summary = json.loads((tmp_path / "out" / "traffic.json").read_text())
    assert summary["traffic"]["sent"] == 0 and summary["router"]["vehicles"] == ["auv1", "auv2"]


def test_the_containers_dashboard_listens_everywhere_so_it_wants_the_operators_login() -> None:
    from shoreside.operator_gate import requires_login

    cmd = SERVICES["dashboard"]["command"]
    host = cmd[cmd.index("--host") + 1]
    assert requires_login(host), host  # 0.0.0.0: never served without the login
    assert "FLEET_DASHBOARD_PASSWORD" in SERVICES["dashboard"]["environment"]
