"""10^4 random and mutated payloads on each key the emulator reads: every one counted, nothing raised, no fault set.

The router runs unthreaded on the in-memory bus and is polled after each payload (its inbound queues never
fill), so the counts are exact: a transmission is undecodable or refused, a truth undecodable or for
another vehicle, a fault command undecodable, refused or answered; a status is rejected by the watch.
"""

from __future__ import annotations

import numpy as np

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.emulator_process import _DoneWatch
from channel_emulator.runtime.router import ChannelRouter, RouterSettings
from fleet.clock import SimClock
from fleet.config import load_config
from fleet.keys import FleetKeys
from fleet.seeds import channel_rng
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import encode
from fleet.wire.messages import AcousticTx, FaultCommand, Status, Truth
from tests.conftest import REPO
from tests.garbage import FLOOD, garbage

KEYS = FleetKeys("unit")
CFG = load_config(REPO / "configs" / "two_vehicles.toml")


def _router(bus: InMemoryBus) -> ChannelRouter:
    return ChannelRouter(
        model=ChannelModel(channel_params(CFG), channel_rng(CFG)), vehicles=tuple(CFG.vehicles), clock=SimClock(),
        keys=KEYS, transport=bus.transport("emulator"), settings=RouterSettings(threaded=False, strict=False),
    ).start()


def _flood(bus: InMemoryBus, router: ChannelRouter, key: str, payloads: list[bytes]) -> None:
    pub = bus.transport("flooder")
    for p in payloads:
        pub.publish(key, p, reliable=True)
        router.poll()


def test_transmissions_truth_and_fault_commands_are_each_counted() -> None:
    bus, rng = InMemoryBus(), np.random.default_rng(3)
    answers: list[bytes] = []
    bus.transport("operator").subscribe(KEYS.faults_applied, lambda k, p: answers.append(p))
    router = _router(bus)
    _flood(bus, router, KEYS.acoustic_tx("auv1"), garbage(encode(AcousticTx(payload=bytes(3000), seq=1)), rng,
                                                          max_bytes=4096))
    s = router.summary()
    refused = s["traffic"]["refused_by"].get("auv1", {})
    assert sum(s["router"]["rejected"].values()) + sum(refused.values()) == FLOOD and s["traffic"]["transmitted"] == 0
    before = sum(s["router"]["rejected"].values())
    truth = encode(Truth(vehicle="zzzzzzzz", t_s=1.0, east_m=0.0, north_m=0.0, depth_m=0.0))
    _flood(bus, router, KEYS.truth("auv1"), garbage(truth, rng))
    assert sum(router.summary()["router"]["rejected"].values()) - before == FLOOD
    _flood(bus, router, KEYS.faults_set, garbage(encode(FaultCommand(request_id="f", action="show")), rng))
    assert len(answers) == FLOOD  # every command answered: applied (a show), refused, or undecodable
    assert router.summary()["router"]["stats"].get("faults_applied", 0) == 0 and not router.summary()["router"]["faults_active"]
    router.close()


def test_statuses_are_each_counted_and_end_nothing() -> None:
    watch = _DoneWatch(KEYS, tuple(CFG.vehicles))
    base = encode(Status(vehicle="zzzzzzzz", t_s=1.0, mode="done", east_m=0.0, north_m=0.0, heading_rad=0.0,
                         cov_xy_m2=np.eye(2), path_length_m=1.0, covered_fraction=1.0, acomms_sent=0,
                         acomms_received=0, router_connected=True, done=True))
    for p in garbage(base, np.random.default_rng(4)):
        watch.on_status(KEYS.telemetry("auv1", "status"), p)
    assert watch.rejections.total == FLOOD and not watch.done
