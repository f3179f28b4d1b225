"""The agent with its journal, over the in-memory bus against the simulator stepped in lockstep: the journal
changes nothing, and an agent stopped mid-survey and started again from its journal flies the very survey
the uninterrupted one flies (every figure equal, the estimated track to the bit)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet.clock import ScaledClock
from fleet.config import load_config
from fleet.journal import Journal, JournalIdentity, code_fingerprint, mission_id
from fleet.keys import FleetKeys
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import decode
from fleet.wire.messages import Setpoint
from simulation.sim_process import FleetSimulator
from tests.conftest import REPO
from vehicle_agent.drivers.sim import SimDriver
from vehicle_agent.runtime.agent_process import AgentSettings, VehicleAgent

KEYS = FleetKeys("resume")
SURVEY = load_config(
    REPO / "configs" / "single_auv.toml",
    ['vehicles.auv1.workspace="50,-60:90,-60:90,-100:50,-100"', "planner.turn_margin_m=10.0",
     "journal.checkpoint_every_s=50.0"],
)


class _Setpoints:
    def __init__(self) -> None:
        self.cond = threading.Condition()  # guards t_s and finished
        self.t_s = -1.0
        self.finished = False
        self.count = 0

    def on(self, key: str, payload: bytes) -> None:
        g = decode(payload, Setpoint)
        with self.cond:
            self.t_s = max(self.t_s, g.t_s)
            self.finished = self.finished or g.finished
            self.count += 1
            self.cond.notify_all()

    def wait_count(self, n: int, timeout_s: float = 30.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.count >= n, timeout_s)

    def wait_for(self, t_s: float, timeout_s: float = 30.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.finished or self.t_s >= t_s - 1e-9, timeout_s)


def _journal(folder: Path) -> tuple[Journal, AgentSettings]:
    j = Journal(folder, JournalIdentity(kind="agent", name="auv1", mission=mission_id(SURVEY)),
                code=code_fingerprint("fleet", "vehicle_agent"))
    j.lock()
    contents = j.read()
    return j, AgentSettings(journal=j, resume=None if contents.empty else contents)


def _survey(folder: Path | None, stop_after: int | None = None, adrift: int = 0) -> dict[str, Any]:
    """The lockstep survey; with ``stop_after`` the agent is stopped once its setpoint for that keyframe is in,
    and a new agent resumes from the journal (the simulator waits, as it would for a late agent, or steps
    ``adrift`` keyframes first with no agent: the vehicle adrift)."""
    bus = InMemoryBus()
    sim = FleetSimulator(SURVEY, bus.transport("sim"), KEYS, ScaledClock(1.0))
    sim.start()  # subscribed before the probe: a setpoint is in the simulator's mailbox before the probe wakes us
    setpoints = _Setpoints()
    bus.transport("probe").subscribe(KEYS.setpoint("auv1"), setpoints.on)
    agents: list[VehicleAgent] = []

    def launch() -> tuple[VehicleAgent, threading.Thread, threading.Event, Journal | None]:
        t = bus.transport(f"agent{len(agents)}")
        j, settings = _journal(folder) if folder is not None else (None, AgentSettings())
        agent = VehicleAgent("auv1", SURVEY, t, SimDriver("auv1", SURVEY, t, KEYS), KEYS, settings=settings)
        agent.start()
        stop = threading.Event()
        th = threading.Thread(target=lambda: agent.run(stop, poll_s=0.01), daemon=True)
        th.start()
        agents.append(agent)
        return agent, th, stop, j

    agent, th, stop, j = launch()
    try:
        k = 0
        while k < 5000:
            k += 1
            assert setpoints.wait_for((k - 1) * SURVEY.estimator.keyframe_s), f"no setpoint for keyframe {k}"
            if stop_after is not None and k - 1 == stop_after:
                stop.set()
                th.join(timeout=30)
                agent.close()
                if j is not None:
                    j.unlock()
                for _ in range(adrift):  # no agent: the simulator goes on without one
                    sim.step(k)
                    k += 1
                n = setpoints.count
                agent, th, stop, j = launch()
                # The resumed agent's first setpoint (its last keyframe's, again) ends the drift its leaving
                # began: the survey goes on as if nothing had happened.
                assert setpoints.wait_count(n + 1)
            sim.step(k)
            if sim.all_finished:
                break
        th.join(timeout=60)
        assert not th.is_alive()
    finally:
        stop.set()
        agent.close()
        sim.close()
        if j is not None:
            j.unlock()
    res = agent.result()
    res["sim"] = sim.summary()["vehicles"]["auv1"]
    assert res["sim"]["stats"].get("late_guidance", 0) == 0  # lockstep: every setpoint in time
    return res


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a["summary"] == b["summary"]
    assert np.array_equal(np.array(a["est_track"]), np.array(b["est_track"]))
    assert a["planned"] == b["planned"]
    assert a["sim"]["truth"] == b["sim"]["truth"] and a["sim"]["path_length_m"] == b["sim"]["path_length_m"]


@pytest.mark.timeout(300)
def test_the_journal_changes_nothing_and_a_resumed_agent_flies_the_same_survey(tmp_path: Path) -> None:
    plain = _survey(None)
    journaled = _survey(tmp_path / "on")
    _same(plain, journaled)
    assert journaled["journal"]["checkpoints_this_run"] >= 2
    resumed = _survey(tmp_path / "crash", stop_after=130)
    _same(plain, resumed)
    r = resumed["journal"]["resumed"]
    assert r is not None and r["checkpoint_seq"] > 0 and r["t_s"] == 130.0
    assert resumed["runtime"]["counts"]["frames"] == plain["runtime"]["counts"]["frames"]
    assert resumed["sim"]["stats"]["agent_left"] == 1 and resumed["sim"]["stats"].get("adrift_steps", 0) == 0


@pytest.mark.timeout(300)
def test_a_vehicle_adrift_while_its_agent_is_down_is_not_credited_with_coverage(tmp_path: Path) -> None:
    """While its agent is down the vehicle drifts with its sonar off (the simulator's truth map records
    nothing); the restarted agent replays those keyframes from the simulator's history and must not credit
    the map with them, whatever its own guidance last said. Every keyframe interval the agent's map was
    credited from is one the sonar recorded over, and no other."""
    plain = _survey(None)
    assert plain["summary"]["recorded_keyframes"] == plain["sim"]["stats"]["recording_steps"] > 0
    adrift = 20
    resumed = _survey(tmp_path / "crash", stop_after=60, adrift=adrift)  # mid-leg
    stats = resumed["sim"]["stats"]
    assert stats["agent_left"] == 1 and stats["adrift_steps"] >= adrift - 1
    assert resumed["runtime"]["counts"]["frames"] == resumed["sim"]["finished_index"]  # it saw the drift
    assert resumed["summary"]["recorded_keyframes"] == stats["recording_steps"]
