"""The simulated autopilot of `fleet mavsim` (no sockets), its command line's errors, the MAVLink codec and
the geodetic frame."""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet.config import load_config
from fleet.errors import ConfigError
from fleet.geodetic import DEFAULT_SIM_ORIGIN_DEG, LocalGeodeticFrame
from fleet.mavlink.codec import MavlinkCodec, mavlink
from fleet.mavlink.endpoint import parse_endpoint
from fleet.mavlink.links import Chunk
from simulation.autopilot import MavsimConfig, SimulatedAutopilot, mission_from_state
from simulation.mavsim_process import MavsimServer, main, resume_state, start_on_mission_clock
from simulation.vehicle import TruthState
from tests.conftest import REPO

CONFIG = REPO / "configs" / "single_auv.toml"


def autopilot(seed: int = 1, **kwargs: Any) -> SimulatedAutopilot:
    return SimulatedAutopilot(load_config(CONFIG), "auv1", MavsimConfig(), np.random.default_rng(seed), **kwargs)


def through(msg: Any, sysid: int = 255, compid: int = 191) -> Any:
    [out] = MavlinkCodec(255, 191).parse(Chunk(MavlinkCodec(sysid, compid).encode(msg), 0))
    return out


def command(cmd: int, *params: float) -> Any:
    p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
    return through(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))


def steps(ap: SimulatedAutopilot, n: int) -> list[Any]:
    return [m for _ in range(n) for m in ap.step(0.0)]


def test_heartbeat_is_ardusub_like_and_follows_mode_and_arming() -> None:
    ap = autopilot()
    hb = next(m for m in steps(ap, 1) if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 19)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    [ack] = ap.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4), 0.0)
    assert ack.get_type() == "COMMAND_ACK" and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 255
    [ack] = ap.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    hb = next(m for m in steps(ap, 6) if m.get_type() == "HEARTBEAT")
    assert hb.custom_mode == 4 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert ap.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, 77), 0.0)[0].result == mavlink.MAV_RESULT_DENIED
    assert ap.handle(command(mavlink.MAV_CMD_NAV_LOITER_UNLIM), 0.0)[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    ap.handle(through(mavlink.MAVLink_set_mode_message(1, 1, 3)), 0.0)
    assert ap.mode == "AUTO"
    assert ap.handle(through(mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)), 0.0) == []


def test_telemetry_has_every_message_and_gps_fixes_only_at_the_surface() -> None:
    ap = autopilot()
    ap.armed, ap.mode = True, "GUIDED"
    ap.handle(through(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0x0DF8, -200.0, 100.0, 5.0, 0, 0, 0, 0, 0, 0, 0, 0)), 0.0)
    types: dict[str, list[Any]] = {}
    fixes_at: list[float] = []
    for _ in range(300):  # 60 s: starts at the surface, dives at 0.5 m/s
        for m in ap.step(0.0):
            types.setdefault(m.get_type(), []).append(m)
            if m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3:
                fixes_at.append(ap.sim.truth.depth_m)
    for name in ("HEARTBEAT", "ATTITUDE", "VISION_POSITION_DELTA", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                 "SCALED_PRESSURE2", "GPS_RAW_INT", "SYSTEM_TIME", "POSITION_TARGET_LOCAL_NED"):
        assert name in types, name
    assert len(types["ATTITUDE"]) == 300 and len(types["HEARTBEAT"]) in (60, 61)  # 1 Hz, from the first step
    assert fixes_at and all(d < 0.2 for d in fixes_at)
    assert any(m.fix_type == mavlink.GPS_FIX_TYPE_NO_FIX for m in types["GPS_RAW_INT"])
    assert ap.sim.truth.depth_m == pytest.approx(5.0)
    vpd = types["VISION_POSITION_DELTA"][-1]
    assert vpd.time_delta_usec == 200_000 and vpd.position_delta[0] == pytest.approx(0.2, abs=0.05)
    t = types["ATTITUDE"]
    assert all(b.time_boot_ms - a.time_boot_ms == 200 for a, b in itertools.pairwise(t))


def test_velocity_targets_steer_and_time_out() -> None:
    ap = autopilot()
    ap.armed, ap.mode = True, "GUIDED"
    east = through(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0x0DC7, 0, 0, 0, 0.0, 1.0, 0, 0, 0, 0, 0, 0))  # 1 m/s east (NED vy)
    for _ in range(60):  # a new setpoint every step for 12 s
        ap.handle(east, 0.0)
        ap.step(0.0)
    assert ap.sim.truth.yaw_rad == pytest.approx(0.0, abs=0.1) and ap.sim.truth.speed_mps > 0.5
    steps(ap, 50)  # none for 10 s: it stops after 3 s
    assert ap.sim.truth.speed_mps < 0.1


def test_state_round_trip_resumes_the_vehicle_and_its_mission(tmp_path: Path) -> None:
    ap = autopilot()
    ap._store_mission([mavlink.MAVLink_mission_item_int_message(1, 1, k, 3, 16, 0, 1, 0, 2, 0, 0, 423584560 + k,
                                                               -710875890, -5.0, 0) for k in range(3)])
    ap.armed, ap.mode = True, "GUIDED"
    ap.handle(through(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0x0DF8, -300.0, 100.0, 5.0, 0, 0, 0, 0, 0, 0, 0, 0)), 0.0)
    steps(ap, 100)
    path = tmp_path / "state.json"
    path.write_text(json.dumps(ap.state(wall_time_s=1e9)))
    resumed = resume_state(path, time_scale=1.0)
    assert resumed is not None
    truth, rows, down_s = resumed
    assert truth == ap.sim.truth and down_s > 0
    ap2 = autopilot(2, start=truth, mission=mission_from_state(rows, 1, 1))
    assert (ap2.sim.truth.east_m, ap2.sim.truth.north_m) == pytest.approx((truth.east_m, truth.north_m))
    assert [m.y for m in ap2.mission] == [m.y for m in ap.mission] and ap2.mode == "MANUAL" and not ap2.armed
    ap2.power_off_for(30.0)
    assert ap2.boot_s == 0.0 and ap2.sim.truth.t_s == pytest.approx(truth.t_s + 30.0)
    path.write_text("{not json")
    with pytest.raises(ConfigError, match="state file"):
        resume_state(path, time_scale=1.0)
    assert resume_state(tmp_path / "missing.json", time_scale=1.0) is None
    assert isinstance(truth, TruthState)


@pytest.mark.parametrize(("args", "message"), [
    (["--listen", "udpout:127.0.0.5:5"], "--listen must be"),
    (["--listen", "tcp:127.0.0.1:notaport"], "port must be an integer"),
    (["--origin", "north"], "--origin must be LAT,LON"),
    (["--vehicle", "nope"], "vehicle 'nope' is not in the config"),
    (["--listen", "none"], "nothing to serve"),
    (["--send-to", "tcp:127.0.0.1:5"], "--send-to must be udpout"),
    (["--time-scale", "0"], "--time-scale must be > 0"),
])
def test_command_line_errors_are_one_line(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--config", str(CONFIG), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fleet mavsim: error:") and message in err and "\n" not in err


def test_endpoints_parse_and_bad_ones_name_the_key() -> None:
    ep = parse_endpoint("tcp:127.0.0.2:5760")
    assert (ep.kind, ep.host, ep.port, str(ep)) == ("tcp", "127.0.0.2", 5760, "tcp:127.0.0.2:5760")
    for bad in ("serial:/dev/ttyACM0:115200", "udpin:0.0.0.0", "tcp:host:0", "udpout::14550"):
        with pytest.raises(ConfigError, match=r"mavlink\.endpoint"):
            parse_endpoint(bad, key="mavlink.endpoint")


def test_codec_parses_streams_apart_and_survives_a_cut_frame() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    a = tx.encode(mavlink.MAVLink_attitude_message(1, 0, 0, 0.5, 0, 0, 0))
    b = tx.encode(mavlink.MAVLink_attitude_message(2, 0, 0, 0.6, 0, 0, 0))
    assert rx.parse(Chunk(a[:10], 0)) == []  # the connection drops mid-frame ...
    [m] = rx.parse(Chunk(b, 1))  # ... and the next connection's frame is not merged with it
    assert m.time_boot_ms == 2 and m.get_seq() == 1
    [m] = rx.parse(Chunk(a[10:] + b"", 0))
    assert m.time_boot_ms == 1


def test_geodetic_frame_round_trips_and_validates() -> None:
    f = LocalGeodeticFrame(*DEFAULT_SIM_ORIGIN_DEG)
    for e, n in ((0.0, 0.0), (250.0, -310.0), (-4000.0, 2500.0)):
        lat, lon = f.to_geodetic(e, n)
        assert f.to_local(lat, lon) == pytest.approx((e, n), abs=1e-3)
    lat, lon = f.to_geodetic(0.0, 1000.0)
    assert lat > DEFAULT_SIM_ORIGIN_DEG[0] and lon == pytest.approx(DEFAULT_SIM_ORIGIN_DEG[1], abs=1e-9)
    assert all(math.isnan(v) for v in f.to_local(math.nan, 0.0))
    with pytest.raises(ValueError, match="origin_lat_deg"):
        LocalGeodeticFrame(95.0, 0.0)


class MemoryLink:
    """An in-memory ByteLink that records what was sent, and when (Unix s)."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, bytes]] = []

    def recv(self, timeout_s: float) -> list[Chunk]:
        time.sleep(timeout_s)
        return []

    def send(self, data: bytes) -> None:
        self.sent.append((time.time(), data))

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        pass

    def types(self, until_unix_s: float = math.inf) -> list[str]:
        codec = MavlinkCodec(255, 191)
        return [m.get_type() for t, d in self.sent if t < until_unix_s for m in codec.parse(Chunk(d, 0))]


def test_on_the_fleets_epoch_the_vehicle_waits_for_mission_time_0_and_its_truth_is_mission_time() -> None:
    scale = 10.0
    link = MemoryLink()
    truths: list[tuple[float, float]] = []  # (truth t_s, mission time when it was offered)
    epoch = time.time() + 0.4
    server = MavsimServer(autopilot(), [link], time_scale=scale, epoch_wall_s=epoch,
                          on_truth=lambda tr: truths.append((tr.t_s, scale * (time.time() - epoch))))
    server.run(duration_s=3.0)
    assert set(link.types(until_unix_s=epoch)) == {"HEARTBEAT"}  # powered, not stepping, before mission time 0
    assert truths[0][0] == pytest.approx(0.2) and truths[-1][0] == pytest.approx(3.0) and len(truths) == 15
    assert all(mission >= t - 1e-3 for t, mission in truths)  # never ahead of the mission clock
    assert all(mission <= t + 1.0 for t, mission in truths)  # nor far behind it on an idle test
    # Started late, it starts at the first whole step after the mission time now.
    assert start_on_mission_clock(-3.0, 0.2) == 0.0 and start_on_mission_clock(12.31, 0.2) == pytest.approx(12.4)


def test_heartbeats_are_at_least_1_hz_of_wall_time_at_any_time_scale() -> None:
    link = MemoryLink()
    server = MavsimServer(autopilot(), [link], time_scale=0.1).start()  # a simulated second is 10 wall s
    try:
        deadline = time.monotonic() + 5.0
        while link.types().count("HEARTBEAT") < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        server.close()
    sent = [t for t, _ in link.sent]
    assert link.types().count("HEARTBEAT") >= 2 and sent[1] - sent[0] == pytest.approx(1.0, abs=0.2)
