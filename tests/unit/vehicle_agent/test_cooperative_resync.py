"""A teammate that restarts without its state (no journal) is back in step within a few slots: its packets
and the other's are used again, instead of every later one being dropped as ``unknown_contact``."""

from __future__ import annotations

from typing import Any

import pytest

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.router import arrival_message
from fleet.config import Config, load_config
from fleet.seeds import channel_rng, vehicle_rngs
from simulation.vehicle import HelmCommand, VehicleSimulator
from tests.conftest import REPO
from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.runtime.journaled_core import JournaledCore

SETS = ['vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
        'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"', "planner.turn_margin_m=15.0",
        "channel.loss_model=\"none\""]


class Pair:
    """Two vehicles fed as their agents feed them, through the channel model; one may restart fresh."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.model = SingleReadingModel.from_config(cfg)
        rngs = vehicle_rngs(cfg)
        self.sims = {n: VehicleSimulator.from_config(cfg, v, rngs[n]) for n, v in cfg.vehicles.items()}
        self.heading0 = {n: s.compass_heading_rad for n, s in self.sims.items()}
        self.cores = {n: JournaledCore(n, cfg, self.model, journal=None) for n in cfg.vehicles}
        self.outs = {n: jc.start(self.heading0[n]) for n, jc in self.cores.items()}
        self.frames: dict[str, list[SensorFrame]] = {n: [] for n in cfg.vehicles}
        self.channel = ChannelModel(channel_params(cfg), channel_rng(cfg))

    def step(self) -> None:
        for n, jc in self.cores.items():
            out = self.outs[n]
            if out is None:
                continue
            frame = self.sims[n].step(self.cfg.estimator.keyframe_s, HelmCommand(out.yaw_rad, out.speed_mps, out.surface))
            self.frames[n].append(frame)
            step = jc.frame(frame)
            self.outs[n] = step.out
            if step.packet is not None:
                positions = {m: (s.truth.east_m, s.truth.north_m, s.truth.depth_m) for m, s in self.sims.items()}
                self.channel.transmit(n, frame.t_s, step.packet, positions)
        t = max(s.truth.t_s for s in self.sims.values())
        for ev in self.channel.due(t):
            if ev.fate != "dropped":
                self.cores[ev.receiver].arrival(arrival_message(ev))

    def restart_fresh(self, name: str) -> None:
        """A new core that caught up on every keyframe (the simulator's history) but on no packet; its past
        slots' packets are made, and never sent."""
        jc = JournaledCore(name, self.cfg, self.model, journal=None)
        out = jc.start(self.heading0[name])
        for f in self.frames[name]:
            out = jc.frame(f).out
        self.cores[name], self.outs[name] = jc, out

    def factors(self, name: str) -> dict[str, Any]:
        return dict(self.cores[name].core.acomms_summary()["factors"])


@pytest.mark.timeout(300)
def test_a_teammate_restarted_without_its_journal_is_back_in_step_within_a_few_slots() -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml", SETS)
    pair = Pair(cfg)
    for _ in range(250):
        pair.step()
    before = {n: pair.factors(n).get("packets_used", 0) for n in cfg.vehicles}
    assert min(before.values()) >= 8
    pair.restart_fresh("auv1")
    slots = 6  # three slots each way
    for _ in range(int(slots * cfg.channel.tdma_slot_s)):
        pair.step()
    f1, f2 = pair.factors("auv1"), pair.factors("auv2")
    assert f2.get("teammate_reset", 0) == 1  # auv2 saw auv1's contact point go back, and started over
    assert f2.get("resynced", 0) >= 1  # auv2 used auv1's start-based packet through its composed chain
    assert f1.get("packets_used", 0) >= 1  # the fresh auv1 used auv2's packets again
    assert f2.get("unknown_contact", 0) + f1.get("unknown_contact", 0) <= 2
    used_then = {n: pair.factors(n).get("packets_used", 0) for n in cfg.vehicles}
    for _ in range(150):
        pair.step()
    after = {n: pair.factors(n).get("packets_used", 0) for n in cfg.vehicles}
    # Both keep using each other's packets: about one per two slots each, as before the restart.
    assert after["auv1"] - used_then["auv1"] >= 5 and after["auv2"] - used_then["auv2"] >= 5
    assert pair.factors("auv2").get("unknown_contact", 0) == f2.get("unknown_contact", 0)
    # auv2's estimate stays consistent: its window is bounded as before, not the whole mission.
    sm = pair.cores["auv2"].core.estimator.smoother
    assert sm.window_size < 400
