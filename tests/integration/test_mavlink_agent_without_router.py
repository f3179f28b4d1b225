"""``fleet agent`` on a MAVLink vehicle surveys with no router to reach, and joins the router when it appears.

A vehicle's computer may dive before the shore station (or the channel emulator) is up, or lose it for
the whole dive. Its agent must not wait for Zenoh: it dead-reckons, plans and flies the survey through the
autopilot (here ``fleet mavsim`` over TCP on 127.0.0.1), keeps retrying its router, and connects when one
starts on its endpoint. The test starts the agent with a router endpoint nobody listens on, checks it is
surveying alone, then starts ``fleet emulator`` on that endpoint part-way through the survey.
"""

from __future__ import annotations

import json
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from commands.up import mavsim_args
from fleet.config import load_config
from tests.conftest import REPO
from tests.integration.fleet_processes import (
    env,
    fleet_argv,
    free_port,
    make_credentials,
    started,
    wait_for,
    with_sets,
)

pytestmark = pytest.mark.slow  # an end-to-end run of tens of seconds: make test-slow (CI runs it)

CONFIG = REPO / "configs" / "two_vehicles_mavlink.toml"
SCALE = 20.0
# auv1 alone in a 60 m x 100 m workspace: a survey of about 850 simulated seconds (about 45 s of wall time).
SHORT = ['vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"', "mission.max_duration_s=3000"]


@pytest.mark.timeout(240)
def test_mavlink_agent_surveys_without_its_router_and_joins_when_it_starts(tmp_path: Path) -> None:
    router = f"tls/127.0.0.1:{free_port()}"
    port = free_port()
    out = tmp_path / "out"
    sets = [*SHORT, f'runtime.router_listen="{router}"', f"runtime.time_scale={SCALE}",
            f'runtime.fleet_id="norouter{port}"', f'vehicles.auv1.mavlink.endpoint="tcp:127.0.0.1:{port}"']
    epoch = repr(time.time() + 3.0)
    creds = make_credentials(tmp_path / "credentials")
    common = ["--config", str(CONFIG), "--epoch", epoch, "--credentials", str(creds), *with_sets(sets)]
    agent_log, emu_log = tmp_path / "agent.log", tmp_path / "emu.log"
    with ExitStack() as stack:
        # The autopilot on the vehicle's endpoint, started as ``fleet up`` starts it.
        stack.enter_context(started(
            fleet_argv("mavsim", *common, *mavsim_args(load_config(CONFIG, sets), "auv1"),
                       "--truth-log", str(tmp_path / "truth.csv")),
            tmp_path / "mavsim.log", env=env()))
        assert wait_for(lambda: "mavsim auv1:" in (tmp_path / "mavsim.log").read_text(), 30.0), \
            (tmp_path / "mavsim.log").read_text()
        agent = stack.enter_context(started(
            fleet_argv("agent", *common, "--out", str(out), "--vehicle", "auv1", "--router", router),
            agent_log, env=env()))
        # About 300 s of the survey with no router anywhere: the agent is alive, flying, and never connected.
        time.sleep(3.0 + 300.0 / SCALE)
        assert agent.poll() is None, agent_log.read_text()
        assert "router connected" not in agent_log.read_text()
        stack.enter_context(started(fleet_argv("emulator", *common, "--out", str(out)), emu_log, env=env()))
        assert wait_for(lambda: "router connected" in agent_log.read_text(), 60.0), agent_log.read_text()
        assert agent.wait(timeout=150) == 0, agent_log.read_text()
    text = agent_log.read_text()
    assert "finished" in text, text
    res = json.loads((out / "agent_auv1.json").read_text())
    assert res["finished"] is True and res["driver"] == "mavlink"
    counts = res["runtime"]["counts"]
    print(f"\nagent without router: counts {counts}; summary {res['summary']}; acomms {res['acomms']}")
    assert counts["router_connects"] == 1
    # The survey went on without the router: it is complete by its estimate, every keyframe was used, and
    # the agent took its slots while alone as well as after it joined.
    summary = res["summary"]
    assert summary["complete"] is True, summary
    assert summary["duration_s"] > 600.0
    assert counts["frames"] >= 0.95 * summary["duration_s"]
    # Every slot it took is a packet published, or refused here while no router could take it.
    refused_here = counts.get("tx_no_router", 0) + counts.get("tx_late", 0)
    assert res["acomms"]["sent"] == counts["tx_published"] + refused_here >= 0.8 * summary["duration_s"] / 20.0
    assert counts["tx_published"] > 0 and counts.get("tx_no_router", 0) > 0  # alone, and after it joined
    # The emulator took every transmission published, all after the join: those of the slots while the
    # router was absent were refused here (tx_no_router), never published into nothing.
    assert 1 <= counts["tx_accepted"] == counts["tx_published"]
