"""``fleet agent`` as a process: it outlives a missing router and joins later; bad input is counted, not fatal."""

from __future__ import annotations

import json
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleet.credentials import load_credentials
from fleet.identities import SIMULATOR
from fleet.keys import FleetKeys
from fleet.transport.port import TransportError
from fleet.transport.zenoh_config import tool_config
from fleet.transport.zenoh_transport import ZenohTransport
from tests.integration.fleet_processes import (
    ONE,
    SMALL_ONE,
    endpoint_sets,
    env,
    fleet_argv,
    make_credentials,
    processes_mentioning,
    router_of,
    started,
    wait_for,
    with_sets,
)

pytestmark = pytest.mark.slow  # an end-to-end run of tens of seconds: make test-slow (CI runs it)

TIME_SCALE = "40.0"


@pytest.mark.timeout(180)
def test_agent_started_before_the_router_waits_then_joins_and_surveys(tmp_path: Path) -> None:
    out = tmp_path / "late_router"
    sets = [*SMALL_ONE, *endpoint_sets("lateroute"), f"runtime.time_scale={TIME_SCALE}"]
    creds = make_credentials(tmp_path / "credentials", vehicles=("auv1",))
    common = ["--config", str(ONE), "--out", str(out), "--credentials", str(creds), *with_sets(sets)]
    with ExitStack() as stack:
        agent = stack.enter_context(started(fleet_argv("agent", *common, "--vehicle", "auv1"), tmp_path / "agent.log",
                                            env=env()))
        log = tmp_path / "agent.log"
        assert wait_for(lambda: "agent auv1: driver sim" in log.read_text(), 30.0), log.read_text()
        time.sleep(3.0)  # no router anywhere: the agent must still be running
        assert agent.poll() is None, log.read_text()
        assert "router connected" not in log.read_text()
        epoch = repr(time.time() + 2.0)
        stack.enter_context(started(fleet_argv("emulator", *common, "--epoch", epoch), tmp_path / "emu.log", env=env()))
        stack.enter_context(started(fleet_argv("sim", *common, "--epoch", epoch), tmp_path / "sim.log", env=env()))
        assert agent.wait(timeout=120) == 0, log.read_text()
        assert wait_for(lambda: not processes_mentioning(str(out)), 20.0), (tmp_path / "emu.log").read_text()
    text = log.read_text()
    assert "router connected" in text and "finished" in text
    res = json.loads((out / "agent_auv1.json").read_text())
    assert res["finished"] is True
    assert res["runtime"]["counts"]["router_connects"] >= 1
    assert res["summary"]["duration_s"] > 300
    # Every keyframe the simulator stepped reached the estimator once, in order (late ones from the history).
    sim = json.loads((out / "sim.json").read_text())["vehicles"]["auv1"]
    assert res["runtime"]["counts"]["frames"] == sim["finished_index"] == res["summary"]["duration_s"]


@pytest.mark.timeout(180)
def test_malformed_messages_on_the_agents_keys_are_counted_and_never_crash_it(tmp_path: Path) -> None:
    out = tmp_path / "garbage"
    sets = [*SMALL_ONE, *endpoint_sets("garbage"), f"runtime.time_scale={TIME_SCALE}"]
    keys = FleetKeys("garbage")
    epoch = repr(time.time() + 3.0)
    creds = make_credentials(tmp_path / "credentials", vehicles=("auv1",))
    common = ["--config", str(ONE), "--out", str(out), "--epoch", epoch, "--credentials", str(creds), *with_sets(sets)]
    lax = env(FLEET_STRICT="0")  # a deployed agent: rejections are counted (strict mode would raise them)
    sent = 0
    with ExitStack() as stack:
        stack.enter_context(started(fleet_argv("emulator", *common), tmp_path / "emu.log", env=env()))
        stack.enter_context(started(fleet_argv("sim", *common), tmp_path / "sim.log", env=env()))
        agent = stack.enter_context(started(fleet_argv("agent", *common, "--vehicle", "auv1"), tmp_path / "agent.log",
                                            env=lax))
        deadline = time.monotonic() + 30
        client: ZenohTransport | None = None
        while client is None:  # as the simulator: the only identity that may publish keyframes
            try:
                client = ZenohTransport(tool_config(router=router_of(sets), timeout_ms=1000, shared_memory=False,
                                                    credentials=load_credentials(creds, SIMULATOR))).start()
            except TransportError:
                assert time.monotonic() < deadline
        stack.callback(client.close)
        log = tmp_path / "agent.log"
        assert wait_for(lambda: "router connected" in log.read_text(), 30.0), log.read_text()
        time.sleep(0.5)  # the agent's subscription reaches the router
        stop = threading.Event()
        garbage = [b"", b"\xff" * 7, b"\x93\x01\x02", b'{"v": 1}', bytes(range(256)) * 4]
        for i in range(40):  # through the first part of the survey
            if agent.poll() is not None or stop.wait(0.1):
                break
            client.publish(keys.sim_frames("auv1"), garbage[i % len(garbage)], reliable=True)
            client.publish(keys.acoustic_rx("auv1"), garbage[i % len(garbage)], reliable=True)  # refused by the ACL
            sent += 1
        assert agent.wait(timeout=120) == 0, (tmp_path / "agent.log").read_text()
    res = json.loads((out / "agent_auv1.json").read_text())
    assert res["finished"] is True and res["summary"]["duration_s"] > 300
    rejected = res["driver_stats"]["rejected"]
    assert sum(rejected.values()) == sent > 0, rejected
    assert res["runtime"]["rejected"] == {}  # nobody but the emulator may publish the agent's arrivals
