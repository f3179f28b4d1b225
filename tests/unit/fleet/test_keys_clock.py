"""Key expressions and clocks."""

from __future__ import annotations

import threading
import time

import pytest

from fleet.clock import ScaledClock, SimClock
from fleet.keys import FleetKeys


def test_keys_are_built_in_one_scheme() -> None:
    k = FleetKeys("trial")
    assert k.acoustic_tx("v1") == "fleet/trial/vehicle/v1/acoustic/tx"
    assert k.acoustic_rx("v1") == "fleet/trial/vehicle/v1/acoustic/rx"
    assert k.telemetry("v2", "map") == "fleet/trial/vehicle/v2/telemetry/map"
    assert k.alive("agent", "v2") == "fleet/trial/alive/agent/v2"
    assert k.parse_vehicle(k.telemetry("auv_7", "status")) == "auv_7"
    assert k.parse_vehicle("fleet/other/vehicle/v1/acoustic/tx") is None


def test_runtime_keys() -> None:
    k = FleetKeys("trial")
    assert k.setpoint("v1") == "fleet/trial/vehicle/v1/setpoint"
    assert k.sim_frames("v1") == "fleet/trial/sim/frames/v1"
    assert k.sim_history("v1", 12) == "fleet/trial/sim/history/v1/12"
    assert k.parse_history_index(k.sim_history("v1", 12)) == ("v1", 12)
    for bad in ("fleet/trial/sim/history/v1/x", "fleet/trial/sim/history/v1", "fleet/o/sim/history/v1/3"):
        assert k.parse_history_index(bad) is None
    with pytest.raises(ValueError):
        k.sim_history("v1", -1)
    assert k.clock == "fleet/trial/emulator/clock"
    assert k.parse_vehicle(k.setpoint("auv2")) == "auv2"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "v$1", "x" * 65])
def test_bad_names_rejected(bad: str) -> None:
    with pytest.raises(ValueError):
        FleetKeys("f").acoustic_tx(bad)


def test_sim_clock_only_moves_forward() -> None:
    c = SimClock()
    c.advance_to(5.0)
    assert c.now_s() == 5.0
    with pytest.raises(ValueError):
        c.advance_to(4.0)


def test_scaled_clock_runs_at_its_scale_and_stops() -> None:
    c = ScaledClock(scale=50.0)
    t0 = c.now_s()
    assert c.sleep_until(t0 + 5.0)  # 0.1 s of wall time
    assert c.now_s() >= t0 + 5.0
    stop = threading.Event()
    stop.set()
    start = time.time()
    assert not c.sleep_until(c.now_s() + 1000.0, stop)
    assert time.time() - start < 1.0
