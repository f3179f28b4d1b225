"""``fleet up`` supervises: an agent killed with SIGKILL (mid-leg, in a turn, just after a packet) is started
again, resumes from its journal with its map, pose graph and plan, and the mission completes in truth on
about the path it would have flown without the kills; the emulator killed for a minute of mission time
comes back with its counts and faults, and the traffic still balances."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fleet.config import load_config
from fleet.keys import FleetKeys
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import decode
from fleet.wire.messages import MapImage, PacketEvent, Status
from tests.conftest import REPO
from tests.integration.fleet_processes import (
    TWO,
    Recorder,
    endpoint_sets,
    env,
    fleet_argv,
    open_client,
    processes_mentioning,
    started,
    wait_for,
    with_sets,
)

# 60 m x 100 m per vehicle: about 740 mission seconds and 650 m each.
SMALL = [
    'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
    'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"',
    "planner.turn_margin_m=15.0",
    "journal.checkpoint_every_s=60.0",
]
# A vehicle whose agent is down drifts with the current. A restart takes about 3 wall seconds here (a new
# Python process with GTSAM, SciPy and Zenoh, on a loaded 2-core machine), 60 mission seconds at 20x: in the
# config's current (up to 0.35 m/s) that alone is 20 m off track and 20 m back per kill (the kill test runs
# at 5x). The kill test
# keeps the mean current and calms its fluctuation, so what it measures is the resumption, not the sea.
CALM = ["current.sigma_mps=0.05"]
# The kill test's workspace: 68 m x 80 m (four legs, about 580 m each). At 56-62 m the last leg is a near
# call (the far-edge rule ends the survey a leg early in process, and a resumed run may not): here both
# vehicles fly four legs either way, so the path compares the resumed run with the in-process one.
KILL_SMALL = [
    'vehicles.auv1.workspace="50,-60:118,-60:118,-140:50,-140"',
    'vehicles.auv2.workspace="250,-60:318,-60:318,-140:250,-140"',
    "planner.turn_margin_m=15.0",
    "journal.checkpoint_every_s=60.0",
]


def _pid(log: Path, label: str) -> int:
    """The newest pid ``fleet up`` printed for a piece (its start line, or its latest restart line)."""
    pids = re.findall(rf"^{label}: .*pid (\d+)", log.read_text(), flags=re.M)
    assert pids, log.read_text()
    return int(pids[-1])


class Watch:
    """auv1's telemetry and the emulator's events, as the test's client hears them."""

    def __init__(self, client: ZenohTransport, keys: FleetKeys) -> None:
        self.status, self.maps, self.events = Recorder(), Recorder(), Recorder()
        client.subscribe(keys.telemetry("auv1", "status"), lambda k, p: self.status.add((time.monotonic(), decode(p, Status))))
        client.subscribe(keys.telemetry("auv1", "map"), lambda k, p: self.maps.add((time.monotonic(), decode(p, MapImage))))
        client.subscribe(keys.emulator_events, lambda k, p: self.events.add((time.monotonic(), decode(p, PacketEvent))))

    def latest_status(self) -> Status | None:
        items = self.status.snapshot()
        return items[-1][1] if items else None

    def live_t_s(self) -> float:
        """The newest mission time the emulator has stamped an event with."""
        return max((e.published_s for _, e in self.events.snapshot()), default=0.0)

    def caught_up(self, after_t_s: float) -> bool:
        """auv1 is past ``after_t_s`` and within 5 s of the fleet's mission time (not catching up on history)."""
        s = self.latest_status()
        return s is not None and s.t_s > after_t_s and s.t_s >= self.live_t_s() - 5.0

    def on_leg(self) -> bool:
        s = self.latest_status()
        return s is not None and s.mode == "leg" and bool(s.recording)

    def in_turn(self) -> bool:
        s = self.latest_status()
        return s is not None and s.mode == "transit" and not s.recording

    def packet_in(self) -> bool:
        """A packet was just delivered to auv1 and its status already counts it."""
        items = self.status.snapshot()
        got = [e for w, e in self.events.snapshot() if e.kind == "rx" and e.receiver == "auv1" and e.fate == "delivered"]
        if len(items) < 2 or not got:
            return False
        (_, prev), (_, now) = items[-2], items[-1]
        return now.acomms_received > prev.acomms_received and now.t_s >= (got[-1].due_time_s or 0.0)

    def map_just_in(self) -> bool:
        """A map came in within the last 30 ms: the state it shows is the agent's at the kill."""
        items = self.maps.snapshot()
        return bool(items) and time.monotonic() - items[-1][0] < 0.03

    def map_before(self, wall: float) -> MapImage:
        return [m for w, m in self.maps.snapshot() if w <= wall][-1]

    def first_map_after(self, wall: float) -> MapImage | None:
        after = [m for w, m in self.maps.snapshot() if w > wall]
        return after[0] if after else None


def _kill_when(up_log: Path, pred: Callable[[], bool], timeout_s: float = 120.0) -> float:
    assert wait_for(pred, timeout_s, step_s=0.02), up_log.read_text()
    wall = time.monotonic()
    os.kill(_pid(up_log, "agent auv1"), signal.SIGKILL)
    return wall


def _reference_paths(sets: list[str]) -> dict[str, float]:
    from simulation.runner import run_mission

    cfg = load_config(TWO, sets)
    return {n: v["path_length_m"] for n, v in run_mission(cfg)["vehicles"].items()}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_an_agent_killed_three_times_resumes_each_time_and_the_mission_completes(tmp_path: Path) -> None:
    out = tmp_path / "up"
    sets = [*KILL_SMALL, *CALM, *endpoint_sets("resume")]
    ep = next(s for s in sets if s.startswith("runtime.router_listen")).split("=", 1)[1].strip('"')
    # At 5x a restart's wall seconds are few mission seconds adrift even when a loaded machine makes them many.
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", "5", "--no-dashboard", "--start-delay",
                      "6", "--timeout", "450", *with_sets(sets))
    log = tmp_path / "up.log"
    kills: list[tuple[str, float]] = []
    with started(argv, log, env=env()) as up:
        client = open_client(ep, 30.0, out / "credentials")
        try:
            watch = Watch(client, FleetKeys("resume"))
            last = 0.0  # mission time of the last kill's resumption
            for what, ready in (("mid-leg", watch.on_leg), ("turn", watch.in_turn), ("after a packet", watch.packet_in)):
                after = last + 60.0
                wall = _kill_when(log, lambda ready=ready, after=after: watch.caught_up(after) and ready()
                                  and watch.map_just_in())
                kills.append((what, wall))
                assert wait_for(lambda wall=wall: watch.first_map_after(wall) is not None, 60.0), log.read_text()
                first = watch.first_map_after(wall)
                assert first is not None
                last = first.t_s
            for what, w in kills:  # nothing the map showed before a kill is lost after it
                before, after = watch.map_before(w), watch.first_map_after(w)
                assert after is not None and after.t_s >= before.t_s, what
                lower = np.count_nonzero(after.image.astype(int) < before.image.astype(int))
                assert lower == 0, (what, lower, before.t_s, after.t_s)
            rc = up.wait(timeout=400)
        finally:
            client.close()
    text = log.read_text()
    assert rc == 0, text
    assert len(re.findall(r"^agent auv1: exited with -9 \(SIGKILL\); restarted \(\d of 3, pid \d+\)$", text,
                          flags=re.M)) == 3, text
    assert wait_for(lambda: not processes_mentioning(str(out)), 10.0)
    agent_log = (out / "logs" / "agent_auv1.log").read_text()
    assert agent_log.count("resumed from its journal") == 3
    result = json.loads((out / "result.json").read_text())
    assert result["distributed"]["restarts"]["agent auv1"] == 3
    assert result["distributed"]["restarts"]["agent auv2"] == 0
    ref = _reference_paths([*KILL_SMALL, *CALM])
    for name, v in result["vehicles"].items():
        assert v["complete"] and v["truth"]["fraction_covered"] >= 0.99, (name, v["truth"], v["estimate"], v["runtime"]["sim"])
        assert abs(v["path_length_m"] - ref[name]) <= 0.05 * ref[name], (name, v["path_length_m"], ref[name])
        factors = v["acomms"]["factors"]
        assert factors.get("unknown_contact", 0) == 0 and factors.get("packets_used", 0) > 10, (name, factors)
    sim = json.loads((out / "sim.json").read_text())["vehicles"]
    for name, v in result["vehicles"].items():  # every keyframe reached the estimator once, across the restarts
        assert v["runtime"]["counts"]["frames"] == sim[name]["finished_index"], name
        # and the map was credited from exactly the intervals the sonar recorded over (none while adrift)
        assert v["recorded_keyframes"] == sim[name]["stats"]["recording_steps"], name
    assert result["vehicles"]["auv1"]["runtime"]["sim"]["adrift_steps"] > 0  # it drifted while its agent was down
    assert result["traffic"]["accounting"]["balanced"] is True


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_the_emulator_killed_for_a_minute_comes_back_with_its_counts_and_faults(tmp_path: Path) -> None:
    out = tmp_path / "emu"
    sets = [*SMALL, *endpoint_sets("emukill")]
    ep = next(s for s in sets if s.startswith("runtime.router_listen")).split("=", 1)[1].strip('"')
    scale = 20.0
    # The first restart waits 60 mission seconds; the emulator's own start adds a little.
    record = out / "mission.mcap"
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", str(scale), "--no-dashboard",
                      "--start-delay", "6", "--timeout", "200", "--restart-delay", str(60.0 / scale),
                      "--record", str(record), *with_sets(sets))
    log = tmp_path / "up.log"
    keys = FleetKeys("emukill")
    with started(argv, log, env=env()) as up:
        client = open_client(ep, 30.0, out / "credentials")
        events = Recorder()
        client.subscribe(keys.emulator_events, lambda k, p: events.add(decode(p, PacketEvent)))
        assert wait_for(lambda: sum(1 for e in events.snapshot() if e.kind == "rx" and e.fate == "delivered") >= 4,
                        90.0), log.read_text()
        fault = subprocess.run(
            fleet_argv("faults", "set", "--config", str(TWO), "--credentials", str(out / "credentials"), "--loss", "0.5", "--model", "bernoulli", "--timeout",
                       "15", *with_sets(sets)),
            capture_output=True, text=True, timeout=30, cwd=REPO, env=env(),
        )
        assert fault.returncode == 0, fault.stderr
        client.close()
        time.sleep(1.0)
        os.kill(_pid(log, "emulator"), signal.SIGKILL)
        killed_wall = time.monotonic()
        assert wait_for(lambda: "emulator: exited with -9 (SIGKILL); restarted" in log.read_text(), 30.0)
        restarted_wall = time.monotonic()
        client = open_client(ep, 30.0, out / "credentials")
        try:
            after = Recorder()
            client.subscribe(keys.emulator_events, lambda k, p: after.add(decode(p, PacketEvent)))
            shown = subprocess.run(fleet_argv("faults", "show", "--config", str(TWO), "--credentials", str(out / "credentials"), "--timeout", "15",
                                              *with_sets(sets)),
                                   capture_output=True, text=True, timeout=30, cwd=REPO, env=env())
            assert "loss bernoulli (p=0.5)" in shown.stdout, shown.stdout + shown.stderr
            # Cooperation resumes: packets are delivered again through the restarted emulator.
            assert wait_for(lambda: any(e.kind == "rx" and e.fate == "delivered" for e in after.snapshot()), 60.0)
            rc = up.wait(timeout=200)
        finally:
            client.close()
    text = log.read_text()
    assert rc == 0, text
    assert (restarted_wall - killed_wall) * scale >= 55.0  # about a minute of mission time without the emulator
    emu_log = (out / "logs" / "emulator.log").read_text()
    assert "resumed from its checkpoint" in emu_log and "loss bernoulli" in emu_log
    back = _wall(next(line for line in emu_log.splitlines() if "resumed from its checkpoint" in line))
    for name in ("auv1", "auv2"):  # the agents reconnected within 5 s of the emulator being back
        lines = (out / "logs" / f"agent_{name}.log").read_text().splitlines()
        assert any("router lost" in line for line in lines), name
        again = [_wall(line) for line in lines if "router connected" in line and _wall(line) >= back - 1.0]
        assert again and again[0] - back <= 5.0, (name, again, back)
    result = json.loads((out / "result.json").read_text())
    assert result["distributed"]["restarts"]["emulator"] == 1
    tr = result["traffic"]
    acc = tr["accounting"]
    assert acc["balanced"] is True, acc
    assert tr["sent"] == tr["delivered"] + tr["range_only"] + tr["partial"] + sum(tr["dropped"].values()) + tr["pending"]
    assert acc["attempted"] == tr["transmitted"] + sum(acc["refused"].values()) + acc["unreported"]
    assert tr["dropped"].get("bernoulli", 0) > 0  # the fault set before the crash applied after it too
    for v in result["vehicles"].values():
        assert v["complete"] and v["truth"]["fraction_covered"] >= 0.99
        assert v["acomms"]["factors"].get("packets_used", 0) > 0
    _check_recording(record, ("auv1", "auv2"))


def _check_recording(path: Path, vehicles: tuple[str, ...]) -> None:
    """The recording of ``fleet up --record`` (which lived through the emulator's crash): the mcap reader opens
    it, every vehicle's map, pose graph and the acoustic events are on schema'd channels, and a sample of
    every channel's messages is valid against its JSON Schema (Foxglove's own for its well-known types)."""
    import jsonschema
    from mcap.reader import make_reader

    per: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        validators: dict[int, jsonschema.Draft202012Validator] = {}
        for schema, ch, m in reader.iter_messages():
            per[ch.topic] = per.get(ch.topic, 0) + 1
            if per[ch.topic] > 5:
                continue
            assert schema is not None and schema.encoding == "jsonschema" and ch.message_encoding == "json"
            v = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            v.validate(json.loads(m.data))
        names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.Grid", "foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.Log", "fleet.PacketEvent",
            "fleet.MapImage", "fleet.PoseGraph"} <= names, names
    for name in vehicles:
        for topic in (f"/{name}/coverage", f"/{name}/pose_graph", f"/{name}/trajectory", f"/{name}/truth"):
            assert per.get(topic, 0) > 3, (topic, sorted(per))
    assert per.get("/fleet/emukill/emulator/events", 0) > 10 and per.get("/acoustic/log", 0) > 10


def _wall(line: str) -> float:
    """The wall time (Unix s) a log line is stamped with."""
    import calendar

    stamp = line.split(" ", 1)[0]
    base, ms = stamp.rstrip("Z").split(".")
    return calendar.timegm(time.strptime(base, "%Y-%m-%dT%H:%M:%S")) + int(ms) / 1000.0
