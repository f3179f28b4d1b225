"""The core is a function of its journal: the same inputs, replayed from the journal (from its start, from a
checkpoint, in another interpreter), give the same state, map cell for cell, window, plan and counters."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.router import arrival_message
from fleet.config import Config, load_config
from fleet.journal import Journal, JournalIdentity, code_fingerprint, mission_id
from fleet.seeds import channel_rng, vehicle_rngs
from simulation.vehicle import HelmCommand, VehicleSimulator
from tests.conftest import REPO
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.runtime.journaled_core import FrameStep, JournaledCore

SETS = ['vehicles.auv1.workspace="50,-60:110,-60:110,-130:50,-130"',
        'vehicles.auv2.workspace="250,-60:310,-60:310,-130:250,-130"', "planner.turn_margin_m=15.0"]


def _journal(cfg: Config, folder: Path, name: str) -> Journal:
    j = Journal(folder / name, JournalIdentity(kind="agent", name=name, mission=mission_id(cfg)),
                code=code_fingerprint("fleet", "vehicle_agent"))
    j.lock()
    return j


def drive(cfg: Config, folder: Path, keyframes: int) -> dict[str, JournaledCore]:
    """Two vehicles fed as the agent feeds its core (frame step, its packet through the channel, arrivals),
    each through a journaled core."""
    model = SingleReadingModel.from_config(cfg)
    rngs = vehicle_rngs(cfg)
    sims = {n: VehicleSimulator.from_config(cfg, v, rngs[n]) for n, v in cfg.vehicles.items()}
    cores = {n: JournaledCore(n, cfg, model, journal=_journal(cfg, folder, n)) for n in cfg.vehicles}
    outs = {}
    for n, jc in cores.items():
        jc.open(first_seq=0, epoch_wall_s=None)
        outs[n] = jc.start(sims[n].compass_heading_rad)
    channel = ChannelModel(channel_params(cfg), channel_rng(cfg))
    for _ in range(keyframes):
        for n, jc in cores.items():
            out = outs[n]
            if out is None:
                continue
            frame = sims[n].step(cfg.estimator.keyframe_s, HelmCommand(out.yaw_rad, out.speed_mps, out.surface))
            step = jc.frame(frame)
            outs[n] = step.out
            if step.packet is not None:
                positions = {m: (s.truth.east_m, s.truth.north_m, s.truth.depth_m) for m, s in sims.items()}
                channel.transmit(n, frame.t_s, step.packet, positions)
            if jc.checkpoint_due():
                jc.checkpoint({"note": n})
        t = max(s.truth.t_s for s in sims.values())
        for ev in channel.due(t):
            if ev.fate != "dropped":
                cores[ev.receiver].arrival(arrival_message(ev))
    for jc in cores.values():
        jc.commit()
    return cores


def state(jc: JournaledCore) -> dict[str, Any]:
    core = jc.core
    sm = core.estimator.smoother
    return {
        "prob": core.coverage.prob_covered_grid.copy(),
        "mean": core.coverage.mean_confidence_grid.copy(),
        "window": (sm.window_start, sm.num_keyframes),
        "belief": (core.belief().east_m, core.belief().north_m, core.belief().yaw_rad),
        "plan": [list(map(tuple, leg)) for leg in core.planned_polylines()],
        "summary": core.summary(),
        "acomms": core.acomms_summary(),
        "track": list(core.est_track),
    }


def same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert np.array_equal(a["prob"], b["prob"]) and np.array_equal(a["mean"], b["mean"])
    for k in ("window", "belief", "plan", "summary", "acomms", "track"):
        assert a[k] == b[k], k


def resumed(cfg: Config, folder: Path, name: str, *, use_checkpoint: bool = True) -> tuple[JournaledCore, int]:
    j = Journal(folder / name, JournalIdentity(kind="agent", name=name, mission=mission_id(cfg)),
                code=code_fingerprint("fleet", "vehicle_agent"))
    contents = j.read(use_checkpoint=use_checkpoint)
    jc = JournaledCore(name, cfg, SingleReadingModel.from_config(cfg), journal=None)
    steps: list[FrameStep] = []
    jc.resume(contents, on_step=steps.append, on_count=lambda n, k: None, on_checkpoint=lambda extra: None)
    return jc, contents.checkpoint_seq


@pytest.mark.timeout(300)
def test_replay_from_the_journal_gives_the_same_state_from_its_start_and_from_a_checkpoint(tmp_path: Path) -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml", [*SETS, "journal.checkpoint_every_s=150.0"])
    live = drive(cfg, tmp_path, 420)
    assert live["auv1"].core.acomms_summary()["factors"].get("packets_used", 0) > 5  # cooperation happened
    assert live["auv1"].checkpoints >= 2
    for name, jc in live.items():
        whole, seq0 = resumed(cfg, tmp_path, name, use_checkpoint=False)
        assert seq0 == 0
        same(state(jc), state(whole))
        fast, seq = resumed(cfg, tmp_path, name)
        assert seq > 0
        same(state(jc), state(fast))


def _digest(cfg_sets: list[str], folder: Path) -> str:
    code = (
        "import hashlib, json, sys\n"
        "from pathlib import Path\n"
        "from fleet.config import load_config\n"
        "from tests.unit.vehicle_agent.runtime.test_journaled_core import resumed, state\n"
        f"cfg = load_config({str(REPO / 'configs' / 'two_vehicles.toml')!r}, {cfg_sets!r})\n"
        f"jc, _ = resumed(cfg, Path({str(folder)!r}), 'auv1', use_checkpoint=False)\n"
        "s = state(jc)\n"
        "h = hashlib.sha256(s['prob'].tobytes() + json.dumps([s['window'], s['belief'], s['plan']]).encode())\n"
        "print(h.hexdigest())\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240, cwd=REPO, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


@pytest.mark.timeout(300)
def test_replay_in_another_interpreter_with_another_hash_seed_gives_the_same_state(tmp_path: Path) -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml", SETS)
    live = drive(cfg, tmp_path, 250)
    s = state(live["auv1"])
    here = hashlib.sha256(s["prob"].tobytes() + json.dumps([s["window"], s["belief"], s["plan"]]).encode())
    assert _digest(SETS, tmp_path) == here.hexdigest()
