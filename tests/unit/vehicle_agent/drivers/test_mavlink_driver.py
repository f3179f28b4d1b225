"""The MAVLink driver's pure parts on constructed pymavlink messages, and the driver on an in-memory link.

No sockets: messages are packed and parsed with pymavlink, the simulated autopilot is stepped directly,
and the driver runs against an in-memory transport.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.clock import ScaledClock, SimClock
from fleet.config import Config, NoiseConfig, load_config
from fleet.errors import ConfigError, NonFiniteReading, RejectedInput
from fleet.geodetic import DEFAULT_SIM_ORIGIN_DEG, LocalGeodeticFrame
from fleet.mavlink.codec import MavlinkCodec, mavlink
from fleet.mavlink.config import MavlinkDriverConfig
from fleet.mavlink.endpoint import parse_endpoint
from fleet.mavlink.links import Chunk
from fleet.rejections import RejectionCounter
from simulation.autopilot import MavsimConfig, SimulatedAutopilot
from tests.conftest import REPO
from vehicle_agent.beliefs import wrap_angle, yaw_from_heading
from vehicle_agent.drivers.mavlink.clock_sync import ClockSync
from vehicle_agent.drivers.mavlink.commands import (
    MissionUpload,
    MissionWaypoint,
    TargetConfirmation,
    mission_items,
    position_target_global,
    position_target_local_ned,
    set_mode_command,
)
from vehicle_agent.drivers.mavlink.decode import (
    Attitude,
    CommandAck,
    Depth,
    DvlDelta,
    DvlVelocity,
    GlobalPosition,
    GpsReading,
    Heartbeat,
    MavlinkDecoder,
    MissionEvent,
    PositionTargetFeedback,
    Reading,
    Reboot,
    depth_from_pressure,
)
from vehicle_agent.drivers.mavlink.keyframes import Keyframe, KeyframeAccumulator
from vehicle_agent.drivers.mavlink.link import LinkEvent, LinkMonitor, MavlinkLink
from vehicle_agent.odometry import OdometryBuilder

CFG = MavlinkDriverConfig()
FRAME = LocalGeodeticFrame(*DEFAULT_SIM_ORIGIN_DEG)
LAT0_E7, LON0_E7 = round(DEFAULT_SIM_ORIGIN_DEG[0] * 1e7), round(DEFAULT_SIM_ORIGIN_DEG[1] * 1e7)


def wire(msg: Any, sysid: int = 1, compid: int = 1) -> bytes:
    return MavlinkCodec(sysid, compid).encode(msg)


def parsed(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """``msg`` as the driver sees it: packed by a sender with these ids and parsed back."""
    out = MavlinkCodec(255, 191).parse(Chunk(wire(msg, sysid, compid), 0))
    assert len(out) == 1, out
    return out[0]


def make_decoder(*, strict: bool = False, **overrides: Any) -> MavlinkDecoder:
    cfg = MavlinkDriverConfig(**overrides) if overrides else CFG
    return MavlinkDecoder(cfg, rejections=RejectionCounter("test decoder", strict=strict))


def decode(msg: Any, t: float = 100.0, dec: MavlinkDecoder | None = None, sysid: int = 1, compid: int = 1) -> list[Reading]:
    dec = dec if dec is not None else make_decoder()
    return dec.decode(parsed(msg, sysid, compid), t)


def attitude(boot_ms: int, yaw: float = 0.0) -> Any:
    return mavlink.MAVLink_attitude_message(boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)


def gps(fix: int, lat_e7: int = LAT0_E7, lon_e7: int = LON0_E7, vel: int = 100, us: int = 5_000_000) -> Any:
    return mavlink.MAVLink_gps_raw_int_message(us, fix, lat_e7, lon_e7, 0, 100, 65535, vel, 65535, 10, 0, 1700)


def gpi(lat_e7: int = LAT0_E7, lon_e7: int = LON0_E7, rel_mm: int = -5000, vx: int = 0, vy: int = 0) -> Any:
    return mavlink.MAVLink_global_position_int_message(5000, lat_e7, lon_e7, rel_mm, rel_mm, vx, vy, 0, 9000)


def vpd(us: int, dt_us: int, pd: tuple[float, float, float], conf: float = 100.0) -> Any:
    return mavlink.MAVLink_vision_position_delta_message(us, dt_us, [0.0, 0.0, 0.0], list(pd), conf)


# ---------------------------------------------------------------------------------------------- decoder: every type


def test_heartbeat_gives_mode_armed_and_vehicle_type() -> None:
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    [hb] = decode(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                   flags, 4, mavlink.MAV_STATE_ACTIVE, 3), t=7.0)
    assert hb == Heartbeat(t_s=7.0, component_id=1, vehicle_type=12, autopilot=3, mode="GUIDED", custom_mode=4,
                           armed=True, system_status=mavlink.MAV_STATE_ACTIVE)
    [rover] = decode(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT, 3,
                                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 3, 3))
    assert isinstance(rover, Heartbeat) and rover.mode == "AUTO" and not rover.armed
    [plain] = decode(mavlink.MAVLink_heartbeat_message(12, 3, 0, 4, 3, 3))
    assert isinstance(plain, Heartbeat) and plain.mode == "MODE(4)"


@pytest.mark.parametrize(("yaw_ned", "heading"), [(0.0, 0.0), (math.pi / 2, math.pi / 2), (-math.pi / 2, 1.5 * math.pi),
                                                  (math.pi, math.pi), (-0.1, 2 * math.pi - 0.1)])
def test_attitude_yaw_is_the_compass_heading(yaw_ned: float, heading: float) -> None:
    [a] = decode(attitude(1000, yaw_ned))
    assert isinstance(a, Attitude)
    assert a.heading_rad == pytest.approx(heading, abs=1e-6)
    assert 0.0 <= a.heading_rad < 2 * math.pi


def test_vision_position_delta_frd_becomes_forward_left() -> None:
    [d] = decode(vpd(3_000_000, 200_000, (0.2, 0.05, -0.01), conf=80.0))
    assert isinstance(d, DvlDelta)
    assert (d.forward_m, d.left_m, d.down_m) == pytest.approx((0.2, -0.05, -0.01), abs=1e-6)
    assert d.dt_s == pytest.approx(0.2) and d.confidence_pct == pytest.approx(80.0)


def test_vision_speed_estimate_ned_becomes_east_north() -> None:
    [v] = decode(mavlink.MAVLink_vision_speed_estimate_message(1_000_000, 0.5, -0.25, 0.1))
    assert isinstance(v, DvlVelocity)
    assert (v.east_mps, v.north_mps, v.down_mps) == pytest.approx((-0.25, 0.5, 0.1))


def test_gps_raw_int_positions_only_with_a_3d_fix() -> None:
    dec = make_decoder()
    lat, lon = FRAME.to_geodetic(120.0, -45.0)
    [g3] = decode(gps(3, round(lat * 1e7), round(lon * 1e7)), dec=dec)
    assert isinstance(g3, GpsReading) and g3.fix_type == 3 and g3.position_m is not None
    assert g3.position_m == pytest.approx((120.0, -45.0), abs=0.02)
    assert g3.h_acc_m == pytest.approx(1.7) and g3.satellites == 10
    [g2] = decode(gps(2, 0, 0), dec=dec)
    assert isinstance(g2, GpsReading) and g2.position_m is None
    assert dec.ignored["gps_no_fix"] == 1 and dec.rejections.total == 0


def test_global_position_int_gives_depth_position_and_enu_velocity() -> None:
    lat, lon = FRAME.to_geodetic(-30.0, 80.0)
    out = decode(gpi(round(lat * 1e7), round(lon * 1e7), rel_mm=-4250, vx=50, vy=-20))
    depth = next(r for r in out if isinstance(r, Depth))
    pos = next(r for r in out if isinstance(r, GlobalPosition))
    assert depth.depth_m == pytest.approx(4.25) and depth.source == "global_position"
    assert (pos.east_m, pos.north_m) == pytest.approx((-30.0, 80.0), abs=0.02)
    assert (pos.vel_east_mps, pos.vel_north_mps) == pytest.approx((-0.2, 0.5))
    assert pos.heading_rad == pytest.approx(math.pi / 2)
    dec = make_decoder()
    assert [type(r) for r in decode(gpi(0, 0), dec=dec)] == [Depth]  # no origin yet: depth only
    assert dec.ignored["no_position"] == 1


@pytest.mark.parametrize("name", ["SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3"])
def test_scaled_pressure_gives_depth_with_the_stated_density(name: str) -> None:
    press = 1013.25 + 1025.0 * 9.80665 * 10.0 / 100.0  # 10 m of sea water
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    [d] = decode(cls(2000, press, 0.0, 1500, 0))
    assert isinstance(d, Depth) and d.source == name.lower()
    assert d.depth_m == pytest.approx(10.0, abs=1e-3)
    fresh = make_decoder(water_density_kg_m3=1000.0)
    [df] = decode(cls(2000, press, 0.0, 1500, 0), dec=fresh)
    assert isinstance(df, Depth) and df.depth_m == pytest.approx(10.25, abs=1e-3)
    assert depth_from_pressure(1013.25) == 0.0


def test_position_target_feedback_in_both_frames() -> None:
    lat, lon = FRAME.to_geodetic(15.0, 25.0)
    [g] = decode(mavlink.MAVLink_position_target_global_int_message(
        100, 6, 0x0DF8, round(lat * 1e7), round(lon * 1e7), -5.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert isinstance(g, PositionTargetFeedback) and g.frame == "global" and g.has_position
    assert (g.east_m, g.north_m, g.depth_m) == pytest.approx((15.0, 25.0, 5.0), abs=0.02)
    [loc] = decode(mavlink.MAVLink_position_target_local_ned_message(100, 1, 0x0DF8, 25.0, 15.0, 5.0,
                                                                    0, 0, 0, 0, 0, 0, 0, 0))
    assert isinstance(loc, PositionTargetFeedback) and loc.frame == "local_ned"
    assert (loc.east_m, loc.north_m, loc.depth_m) == pytest.approx((15.0, 25.0, 5.0))
    [vel] = decode(mavlink.MAVLink_position_target_local_ned_message(100, 1, 0x0DC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0))
    assert isinstance(vel, PositionTargetFeedback) and not vel.has_position


def test_mission_and_command_messages_for_us_and_for_others() -> None:
    dec = make_decoder()
    [req] = decode(mavlink.MAVLink_mission_request_int_message(255, 191, 3, 0), dec=dec)
    assert req == MissionEvent(t_s=100.0, kind="request", seq=3, result=0)
    [ack] = decode(mavlink.MAVLink_mission_ack_message(255, 191, 0, 0), dec=dec)
    assert isinstance(ack, MissionEvent) and ack.kind == "ack" and ack.result == 0
    [cur] = decode(mavlink.MAVLink_mission_current_message(2, 5, 0, 0), dec=dec)
    assert isinstance(cur, MissionEvent) and cur.kind == "current" and cur.seq == 2
    [reached] = decode(mavlink.MAVLink_mission_item_reached_message(4), dec=dec)
    assert isinstance(reached, MissionEvent) and reached.kind == "reached" and reached.seq == 4
    [cmd] = decode(mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 255, 191), dec=dec)
    assert cmd == CommandAck(t_s=100.0, command=176, result=0)
    assert decode(mavlink.MAVLink_mission_request_int_message(200, 1, 3, 0), dec=dec) == []
    assert decode(mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 7, 1), dec=dec) == []
    assert dec.ignored["not_for_us"] == 2


def test_unused_types_and_own_echo_are_ignored_not_rejected() -> None:
    dec = make_decoder()
    assert decode(mavlink.MAVLink_local_position_ned_message(1, 0, 0, 0, 0, 0, 0), dec=dec) == []
    assert decode(attitude(1), dec=dec, sysid=255, compid=191) == []
    assert dec.ignored == Counter({"unhandled": 1, "own_echo": 1}) and dec.rejections.total == 0


# ---------------------------------------------------------------------------------------------- decoder: bad input

BAD_VALUES = [
    (attitude(1000, math.nan), "nonfinite"),
    (attitude(1000, 7.0), "angle_out_of_range"),
    (mavlink.MAVLink_attitude_message(1000, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0), "nonfinite"),
    (vpd(1_000_000, 200_000, (math.nan, 0.0, 0.0)), "nonfinite"),
    (vpd(1_000_000, 0, (0.1, 0.0, 0.0)), "dvl_dt_out_of_range"),
    (vpd(1_000_000, 60_000_000, (0.1, 0.0, 0.0)), "dvl_dt_out_of_range"),
    (vpd(1_000_000, 100_000, (100.0, 0.0, 0.0)), "speed_absurd"),
    (vpd(1_000_000, 200_000, (0.1, 0.0, 0.0), conf=500.0), "value_out_of_range"),
    (mavlink.MAVLink_vision_speed_estimate_message(1, math.inf, 0.0, 0.0), "nonfinite"),
    (mavlink.MAVLink_vision_speed_estimate_message(1, 40.0, 0.0, 0.0), "speed_absurd"),
    (gps(3, 950_000_000, LON0_E7), "lat_lon_out_of_range"),
    (gps(3, LAT0_E7, -1_900_000_000), "lat_lon_out_of_range"),
    (gps(3, LAT0_E7 + 50_000_000, LON0_E7), "position_too_far"),
    (gps(4, LAT0_E7, LON0_E7, vel=20_000), "speed_absurd"),
    (gpi(vx=32_000), "speed_absurd"),
    (gpi(rel_mm=50_000), "depth_out_of_range"),
    (gpi(lat_e7=-950_000_000), "lat_lon_out_of_range"),
    (mavlink.MAVLink_scaled_pressure2_message(1, math.nan, 0.0, 0, 0), "nonfinite"),
    (mavlink.MAVLink_scaled_pressure2_message(1, 1.3e6, 0.0, 0, 0), "depth_out_of_range"),
    (mavlink.MAVLink_scaled_pressure_message(1, 10.0, 0.0, 0, 0), "depth_out_of_range"),
    (mavlink.MAVLink_position_target_local_ned_message(1, 1, 0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), "nonfinite"),
    (mavlink.MAVLink_position_target_global_int_message(1, 6, 0, LAT0_E7, LON0_E7, math.inf, 0, 0, 0, 0, 0, 0, 0, 0),
     "nonfinite"),
]


@pytest.mark.parametrize(("msg", "reason"), BAD_VALUES, ids=[f"{m.get_type()}-{r}" for m, r in BAD_VALUES])
def test_out_of_range_and_nonfinite_values_are_rejected_and_counted(msg: Any, reason: str) -> None:
    dec = make_decoder()
    assert decode(msg, dec=dec) == []
    assert dec.rejections.as_dict() == {reason: 1}


def test_strict_mode_raises_the_rejection() -> None:
    with pytest.raises(NonFiniteReading):
        decode(attitude(1000, math.nan), dec=make_decoder(strict=True))
    with pytest.raises(RejectedInput, match="other_system"):
        decode(attitude(1000), dec=make_decoder(strict=True), sysid=9)


def test_messages_from_other_systems_are_rejected() -> None:
    dec = make_decoder()
    for sysid in (2, 255, 9):
        assert decode(attitude(1000), dec=dec, sysid=sysid) == []
    assert decode(attitude(1000), dec=dec, sysid=1, compid=197) != []  # any component of the vehicle
    assert dec.rejections.as_dict() == {"other_system": 3}


def test_broken_frames_and_unknown_ids_are_rejected() -> None:
    dec = make_decoder()
    good = bytearray(wire(attitude(1000)))
    good[-1] ^= 0xFF  # CRC
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00, 0x42, 0x00, 0x00])  # id 12345, not in the dialect
    codec = MavlinkCodec(255, 191)
    msgs = codec.parse(Chunk(b"\x01\x02garbage" + bytes(good) + unknown + wire(attitude(2000)), 0))
    readings = [r for m in msgs for r in dec.decode(m, 5.0)]
    assert [type(r) for r in readings] == [Attitude]
    assert dec.rejections.as_dict() == {"bad_frame": 2, "unknown_message": 1}


def test_sequence_gaps_are_counted_as_lost_messages() -> None:
    dec, codec, rx = make_decoder(), MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    frames = [codec.encode(attitude(100 * k)) for k in range(1, 11)]
    for k in (0, 1, 2, 5, 6, 9):  # 3, 4, 7, 8 lost
        for m in rx.parse(Chunk(frames[k], 0)):
            dec.decode(m, 1.0 + k)
    assert dec.lost_messages == 4


# ---------------------------------------------------------------------------------------------- time


def test_clock_offset_is_the_lowest_latency_sample() -> None:
    sync = ClockSync(tolerance_s=2.0)
    rng = np.random.default_rng(3)
    offset = 1000.0
    for k in range(200):
        remote = 0.1 * k
        latency = 0.005 + rng.exponential(0.05)
        m = sync.map(remote, remote + offset + latency)
        assert m.t_s is not None and m.t_s <= remote + offset + latency
    assert sync.offset_s == pytest.approx(offset + 0.005, abs=0.01)


def test_one_forged_timestamp_does_not_move_the_clock() -> None:
    sync = ClockSync(tolerance_s=1.0)
    for k in range(20):
        sync.map(50.0 + k, 150.0 + k)
    assert sync.map(1e6, 170.0).t_s is None  # far in the future: held
    assert sync.map(2.0, 170.1).t_s is None  # far in the past: held
    m = sync.map(70.0, 170.0)
    assert m.t_s == pytest.approx(170.0) and m.event == "none"


def test_reboot_reanchors_after_agreeing_samples() -> None:
    sync = ClockSync(tolerance_s=1.0, confirm=3)
    for k in range(30):
        sync.map(500.0 + k, 1000.0 + k)
    events = [sync.map(0.1 * k, 1040.0 + 0.1 * k) for k in range(1, 6)]
    assert [e.t_s is None for e in events[:2]] == [True, True]
    assert events[2].event == "reboot" and events[2].t_s == pytest.approx(1040.3)
    assert events[4].event == "none" and events[4].t_s == pytest.approx(1040.5)


def test_late_delivery_keeps_the_offset_and_a_reboot_during_an_outage_reanchors() -> None:
    sync = ClockSync(tolerance_s=1.0, restart_after=3.0)
    for k in range(30):
        sync.map(float(k), 100.0 + k)
    m = sync.map(30.0, 135.0)  # 5 s late: mapped to when it was sent
    assert m.t_s == pytest.approx(130.0) and m.event == "none"
    # Rebooted during a 60 s outage: boot time 40 s is ahead of the last (30 s), yet 50 s behind.
    out = [sync.map(40.0 + 0.5 * k, 200.0 + 0.5 * k) for k in range(10)]
    assert out[0].t_s == pytest.approx(40.0 + 100.0)
    reboot = next(i for i, r in enumerate(out) if r.event == "reboot")
    assert out[reboot].t_s == pytest.approx(200.0 + 0.5 * reboot)
    assert out[-1].t_s == pytest.approx(204.5)


def test_decoder_maps_boot_time_and_reports_a_reboot() -> None:
    dec = make_decoder(clock_tolerance_s=1.0)
    t0 = 1000.0
    for k in range(10):
        [a] = decode(attitude(100_000 + 100 * k), t=t0 + 0.1 * k + 0.02 * (k % 3), dec=dec)
        assert a.t_s == pytest.approx(t0 + 0.1 * k, abs=0.05)
    # A DVL message of the same component on the same boot clock, in microseconds.
    [d] = decode(vpd(100_500_000, 200_000, (0.2, 0.0, 0.0)), t=t0 + 0.7, dec=dec)
    assert d.t_s == pytest.approx(t0 + 0.5, abs=0.01)
    # The autopilot reboots: its boot clock restarts near 0.
    out = [decode(attitude(500 + 100 * k), t=t0 + 30.0 + 0.1 * k, dec=dec) for k in range(4)]
    assert out[0] == [] and out[1] == []
    assert isinstance(out[2][0], Reboot) and out[2][0].component_id == 1
    assert isinstance(out[2][1], Attitude) and out[2][1].t_s == pytest.approx(t0 + 30.2, abs=1e-6)
    assert isinstance(out[3][0], Attitude) and out[3][0].t_s == pytest.approx(t0 + 30.3, abs=1e-6)
    assert dec.ignored["clock_unconfirmed"] == 2 and dec.rejections.total == 0


# ---------------------------------------------------------------------------------------------- keyframes


def small_config() -> Config:
    return load_config(REPO / "configs" / "single_auv.toml")


def fly_autopilot(seconds: float, *, seed: int = 4, target: tuple[float, float, float] | None = (150.0, -90.0, 5.0),
                  drop: set[int] | None = None) -> tuple[list[Keyframe], SimulatedAutopilot, list[tuple[float, float, float, float]],
                                                      MavlinkDecoder, KeyframeAccumulator]:
    """Step a simulated autopilot, send its telemetry through pymavlink, decode and accumulate it."""
    cfg = small_config()
    # The true start exactly where configured (no start error drawn): the odometry is checked against truth.
    ap = SimulatedAutopilot(cfg, "auv1", MavsimConfig(), np.random.default_rng(seed), start_error=False)
    ap.armed = True
    ap.mode = "GUIDED"
    if target is not None:
        msg = position_target_global(FRAME, target_system=1, target_component=1, east_m=target[0],
                                     north_m=target[1], depth_m=target[2])
        ap.handle(parsed(msg, 255, 191), 0.0)
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    dec = make_decoder(strict=True)
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, rejections=RejectionCounter("kf", strict=True))
    rng = np.random.default_rng(1)
    tr0 = ap.sim.truth
    track = [(tr0.t_s, tr0.east_m, tr0.north_m, tr0.yaw_rad)]
    keyframes: list[Keyframe] = []
    for k in range(round(seconds / ap.sim_cfg.step_s)):
        msgs = ap.step(0.0)
        tr = ap.sim.truth
        track.append((tr.t_s, tr.east_m, tr.north_m, tr.yaw_rad))
        if drop and k in drop:
            continue
        rx_t = 500.0 + tr.t_s + 0.002 + rng.exponential(0.01)  # agent clock = boot time + 500 s + latency
        for m in rx.parse(Chunk(b"".join(tx.encode(m) for m in msgs), 0)):
            for r in dec.decode(m, rx_t):
                keyframes.extend(acc.add(r))
    return keyframes, ap, track, dec, acc


def truth_at(track: list[tuple[float, float, float, float]], t: float) -> tuple[float, float, float]:
    i = min(range(len(track)), key=lambda j: abs(track[j][0] - t))
    assert abs(track[i][0] - t) < 0.05
    return track[i][1], track[i][2], track[i][3]


def test_keyframes_from_the_simulated_autopilot_are_the_simulators_odometry() -> None:
    keyframes, ap, track, dec, acc = fly_autopilot(120.0)
    assert 110 <= len(keyframes) <= 121
    errors = []
    for kf in keyframes[2:]:
        f = kf.frame
        assert f.dt_s == pytest.approx(1.0, abs=0.05) and kf.dvl_gap_s == 0.0
        e0, n0, yaw0 = truth_at(track, f.t_s - f.dt_s - 500.0)
        e1, n1, _ = truth_at(track, f.t_s - 500.0)
        c, s = math.cos(yaw0), math.sin(yaw0)
        true_body = (c * (e1 - e0) + s * (n1 - n0), -s * (e1 - e0) + c * (n1 - n0))
        meas = (f.dvl_body_mps[0] * f.dt_s, f.dvl_body_mps[1] * f.dt_s)
        errors.append((meas[0] - true_body[0], meas[1] - true_body[1]))
        _, _, yaw1 = truth_at(track, f.t_s - 500.0)
        assert abs(wrap_angle(yaw_from_heading(f.compass_heading_rad) - yaw1)) < math.radians(2.0)
        assert f.depth_m == pytest.approx(ap.sim.truth.depth_m if f.t_s > 520 else f.depth_m, abs=0.6)
    err = np.array(errors)
    sigma = small_config().noise.dvl_sigma_mps * 1.0  # the estimator's model: sigma_v * dt per axis
    # The per-step noise is scaled so the keyframe average has the configured sigma (within sampling error).
    assert np.abs(err.mean(axis=0)).max() < 0.6 * sigma
    assert 0.6 * sigma < err.std(axis=0).min() and err.std(axis=0).max() < 1.5 * sigma
    assert dec.rejections.total == 0 and acc.rejections.total == 0


def test_odometry_builder_consumes_the_keyframes_and_dead_reckons() -> None:
    keyframes, _, track, _, acc = fly_autopilot(150.0)
    assert acc.start_heading_rad is not None
    odo = OdometryBuilder(NoiseConfig(), initial_heading_rad=acc.start_heading_rad,
                          rejections=RejectionCounter("odometry", strict=True))
    e0, n0, _ = truth_at(track, keyframes[0].frame.t_s - keyframes[0].frame.dt_s - 500.0)
    x, y, yaw = e0, n0, yaw_from_heading(acc.start_heading_rad)
    for kf in keyframes:
        o = odo.build(kf.frame.t_s, kf.frame.dt_s, kf.frame.dvl_body_mps, kf.frame.compass_heading_rad)
        x += math.cos(yaw) * o.dx_m - math.sin(yaw) * o.dy_m
        y += math.sin(yaw) * o.dx_m + math.cos(yaw) * o.dy_m
        yaw += o.dtheta_rad
    e1, n1, _ = truth_at(track, keyframes[-1].frame.t_s - 500.0)
    assert math.hypot(e1 - e0, n1 - n0) > 100.0  # it went somewhere
    assert math.hypot(x - e1, y - n1) < 1.5  # dead reckoning over ~150 m
    assert odo.rejections.total == 0


def test_gps_fixes_come_only_with_a_3d_fix_at_the_surface() -> None:
    keyframes, _, track, _, acc = fly_autopilot(40.0, target=(150.0, -90.0, 5.0))
    fixes = [(kf.frame.t_s, kf.frame.gps) for kf in keyframes if kf.frame.gps is not None]
    # Starts at the surface: fixes every gps_fix_interval_s until the dive (0.5 m/s, below 0.2 m within 1 s).
    assert 1 <= len(fixes) <= 2
    for t, fix in fixes:
        assert fix is not None and fix.t_s == t and fix.sigma_m == 1.7
        e, n, _ = truth_at(track, t - 500.0)
        assert math.hypot(fix.east_m - e, fix.north_m - n) < 8.0
    assert acc.stats["gps_submerged"] == 0  # GPS_RAW_INT without a fix once submerged, so none were dropped
    acc2 = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7)
    acc2.add(Depth(t_s=0.0, depth_m=3.0, source="global_position"))
    acc2.add(GpsReading(t_s=0.5, fix_type=3, satellites=9, position_m=(1.0, 2.0), h_acc_m=None))
    assert acc2.stats["gps_submerged"] == 1


def feed(acc: KeyframeAccumulator, readings: Sequence[Reading]) -> list[Keyframe]:
    return [kf for r in readings for kf in acc.add(r)]


def straight_east(t_end: float, *, step: float = 0.2, speed: float = 1.0, skip: tuple[float, float] = (0.0, 0.0)) -> list[Reading]:
    """Heading east (090) at ``speed``; DVL deltas of ``step``, none in the time window ``skip``."""
    out: list[Reading] = [Depth(t_s=0.0, depth_m=5.0, source="global_position")]
    k = 1
    while k * step <= t_end + 1e-9:
        t = k * step
        out.append(Attitude(t_s=t, heading_rad=math.pi / 2, roll_rad=0.0, pitch_rad=0.0))
        if not skip[0] < t <= skip[1]:
            out.append(DvlDelta(t_s=t, dt_s=step, forward_m=speed * step, left_m=0.0, down_m=0.0, confidence_pct=100.0))
        k += 1
    return out


def test_a_lost_dvl_message_is_filled_and_a_long_gap_is_its_own_keyframe() -> None:
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, max_dvl_gap_s=5.0)
    kfs = feed(acc, straight_east(6.0, skip=(2.1, 2.3)))
    assert all(kf.frame.dvl_body_mps == pytest.approx((1.0, 0.0)) for kf in kfs)
    assert sum(kf.dvl_gap_s for kf in kfs) == pytest.approx(0.2)
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, max_dvl_gap_s=5.0)
    kfs = feed(acc, straight_east(20.0, skip=(2.9, 11.9)))  # no DVL from 2.8 s to 11.8 s
    gap = [kf for kf in kfs if kf.dvl_gap_s > 5.0]
    assert len(gap) == 1 and gap[0].dvl_gap_s == pytest.approx(9.0)
    assert gap[0].frame.dvl_body_mps == pytest.approx((0.0, 0.0))  # unknown motion: none, for the owner to widen
    assert sum(kf.frame.dt_s for kf in kfs) == pytest.approx(kfs[-1].frame.t_s - kfs[0].frame.t_s + kfs[0].frame.dt_s)
    assert all(kf.frame.dvl_body_mps == pytest.approx((1.0, 0.0)) for kf in kfs if kf.dvl_gap_s == 0.0)


def test_keyframes_end_on_whole_keyframe_times_of_the_agents_clock() -> None:
    """Mapped times carry the clock offset and jitter; keyframes still end on k * keyframe_s exactly, where the
    TDMA slots start, and the DVL interval across such a time is split there."""
    keyframes, *_ = fly_autopilot(60.0)
    ends = [kf.frame.t_s for kf in keyframes]
    assert ends == [float(round(t)) for t in ends]
    assert all(kf.frame.dt_s == 1.0 for kf in keyframes[1:])
    assert 0.5 <= keyframes[0].frame.dt_s < 1.5
    # Deltas of 0.3 s starting 0.37 s into the clock: the straddling ones are split in proportion to time.
    acc = KeyframeAccumulator(keyframe_s=2.0, gps_sigma_m=1.7)
    readings: list[Reading] = [Depth(t_s=0.0, depth_m=5.0, source="global_position")]
    for k in range(1, 60):
        t = 0.37 + 0.3 * k
        readings.append(Attitude(t_s=t, heading_rad=math.pi / 2, roll_rad=0.0, pitch_rad=0.0))
        readings.append(DvlDelta(t_s=t, dt_s=0.3, forward_m=0.45, left_m=0.0, down_m=0.0, confidence_pct=100.0))
    kfs = feed(acc, readings)
    assert [kf.frame.t_s for kf in kfs] == [2.0 * k for k in range(1, len(kfs) + 1)]
    assert kfs[0].frame.dt_s == pytest.approx(2.0 - 0.37)
    assert all(kf.frame.dvl_body_mps == pytest.approx((1.5, 0.0), abs=1e-9) for kf in kfs)  # 0.45 m per 0.3 s
    # Speed estimates too.
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, dvl_source="vision_speed_estimate")
    readings = [Depth(t_s=0.0, depth_m=5.0, source="global_position")]
    for k in range(0, 40):
        t = 0.013 + 0.15 * k
        readings.append(Attitude(t_s=t, heading_rad=0.0, roll_rad=0.0, pitch_rad=0.0))
        readings.append(DvlVelocity(t_s=t, east_mps=0.0, north_mps=0.5, down_mps=0.0))
    kfs = feed(acc, readings)
    assert [kf.frame.t_s for kf in kfs] == [1.0 * k for k in range(1, len(kfs) + 1)] and len(kfs) == 5
    assert all(kf.frame.dvl_body_mps == pytest.approx((0.5, 0.0), abs=1e-9) for kf in kfs)


def test_a_turn_is_rotated_into_the_keyframe_start_frame() -> None:
    """Turning at 10 deg/s, 1 m/s: the keyframe's body-frame displacement is the chord seen from its start."""
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7)
    rate = math.radians(10.0)  # clockwise: heading increases
    out: list[Reading] = [Depth(t_s=0.0, depth_m=5.0, source="global_position")]
    step = 0.05
    for k in range(0, 41):
        t = k * step
        out.append(Attitude(t_s=t, heading_rad=(rate * t) % (2 * math.pi), roll_rad=0.0, pitch_rad=0.0))
        if k:
            # Over one step the chord, expressed in the body frame at the step's end (turned by -rate*step).
            a = rate * step
            chord = 2 * math.sin(a / 2) / rate
            out.append(DvlDelta(t_s=t, dt_s=step, forward_m=chord * math.cos(a / 2), left_m=chord * math.sin(a / 2),
                                down_m=0.0, confidence_pct=100.0))
    kfs = feed(acc, out)
    f = kfs[0].frame
    theta = rate * f.dt_s
    chord = 2 * math.sin(theta / 2) / rate
    assert (f.dvl_body_mps[0] * f.dt_s, f.dvl_body_mps[1] * f.dt_s) == pytest.approx(
        (chord * math.cos(theta / 2), -chord * math.sin(theta / 2)), abs=1e-6)


def test_speed_estimates_are_integrated_into_keyframes() -> None:
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, dvl_source="vision_speed_estimate")
    out: list[Reading] = [Depth(t_s=0.0, depth_m=5.0, source="global_position")]
    for k in range(0, 31):
        t = 0.1 * k
        out.append(Attitude(t_s=t, heading_rad=0.0, roll_rad=0.0, pitch_rad=0.0))  # north
        out.append(DvlVelocity(t_s=t, east_mps=0.1, north_mps=0.8, down_mps=0.0))
    kfs = feed(acc, out)
    assert len(kfs) == 3
    for kf in kfs:
        assert kf.frame.dvl_body_mps == pytest.approx((0.8, -0.1), abs=1e-9)  # forward north, left is west


def test_keyframes_wait_for_a_heading_and_a_depth() -> None:
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7)
    dvl = [DvlDelta(t_s=0.2 * k, dt_s=0.2, forward_m=0.2, left_m=0.0, down_m=0.0, confidence_pct=100.0)
           for k in range(1, 11)]
    assert feed(acc, dvl) == [] and acc.stats["dvl_before_heading"] == 10
    acc.add(Attitude(t_s=2.0, heading_rad=1.0, roll_rad=0.0, pitch_rad=0.0))
    dvl2 = [DvlDelta(t_s=2.0 + 0.2 * k, dt_s=0.2, forward_m=0.2, left_m=0.0, down_m=0.0, confidence_pct=100.0)
            for k in range(1, 11)]
    assert feed(acc, dvl2) == [] and acc.stats["keyframe_waits_depth"] > 0
    [kf] = acc.add(Depth(t_s=4.0, depth_m=2.0, source="global_position"))
    assert kf.frame.depth_m == 2.0 and kf.frame.dt_s == pytest.approx(2.0)
    assert kf.frame.compass_heading_rad == 1.0 and acc.start_heading_rad == 1.0


finite = st.floats(-1e6, 1e6, allow_nan=False)
readings_strategy = st.lists(st.one_of(
    st.builds(Attitude, t_s=st.floats(0, 100), heading_rad=st.floats(0, 6.283), roll_rad=st.just(0.0),
              pitch_rad=st.just(0.0)),
    st.builds(DvlDelta, t_s=st.floats(0, 100), dt_s=st.floats(1e-3, 10), forward_m=st.floats(-20, 20),
              left_m=st.floats(-20, 20), down_m=st.just(0.0), confidence_pct=st.just(100.0)),
    st.builds(DvlVelocity, t_s=st.floats(0, 100), east_mps=st.floats(-10, 10), north_mps=st.floats(-10, 10),
              down_mps=st.just(0.0)),
    st.builds(Depth, t_s=st.floats(0, 100), depth_m=st.floats(-10, 100), source=st.just("global_position")),
    st.builds(GpsReading, t_s=st.floats(0, 100), fix_type=st.integers(0, 6), satellites=st.just(8),
              position_m=st.none() | st.tuples(finite, finite), h_acc_m=st.none()),
), max_size=80)


@settings(max_examples=150, deadline=None)
@given(readings=readings_strategy, source=st.sampled_from(["vision_position_delta", "vision_speed_estimate"]))
def test_keyframes_are_always_finite(readings: list[Reading], source: str) -> None:
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, dvl_source=source,  # type: ignore[arg-type]
                              rejections=RejectionCounter("kf", strict=True))
    for kf in feed(acc, readings):
        f = kf.frame
        values = [f.t_s, f.dt_s, *f.dvl_body_mps, f.compass_heading_rad, f.depth_m]
        if f.gps is not None:
            values += [f.gps.east_m, f.gps.north_m, f.gps.sigma_m]
        assert all(math.isfinite(v) for v in values) and f.dt_s > 0 and kf.dvl_gap_s >= 0


# ---------------------------------------------------------------------------------------------- link and guidance


def test_link_monitor_states() -> None:
    mon = LinkMonitor(3.0)
    assert mon.state == "waiting" and not mon.is_up and mon.check(100.0) is None
    assert mon.heartbeat(0.0) == LinkEvent(0.0, "connected")
    assert mon.heartbeat(1.0) is None and mon.check(3.9) is None
    ev = mon.check(4.1)
    assert ev is not None and ev.kind == "lost" and mon.state == "lost" and mon.losses == 1
    assert mon.check(10.0) is None
    ev = mon.heartbeat(20.0)
    assert ev is not None and ev.kind == "recovered" and mon.is_up
    assert mon.reboot(20.5).kind == "reboot" and mon.reboots == 1
    assert mon.check(24.0) is not None and mon.state == "lost"


def test_set_mode_uses_the_vehicle_types_mode_numbers() -> None:
    sub = set_mode_command(mavlink.MAV_TYPE_SUBMARINE, "GUIDED", target_system=1, target_component=1)
    rover = set_mode_command(mavlink.MAV_TYPE_SURFACE_BOAT, "GUIDED", target_system=1, target_component=1)
    assert sub is not None and rover is not None
    assert sub.command == mavlink.MAV_CMD_DO_SET_MODE and sub.param2 == 4.0
    assert rover.param2 == 15.0
    assert set_mode_command(mavlink.MAV_TYPE_SUBMARINE, "LOITER_UNLIM", target_system=1, target_component=1) is None


def test_position_targets_reach_the_autopilot_in_the_local_frame_and_are_confirmed() -> None:
    ap = SimulatedAutopilot(small_config(), "auv1", MavsimConfig(), np.random.default_rng(1))
    ap.mode = "GUIDED"
    for msg in (position_target_global(FRAME, target_system=1, target_component=1, east_m=120.5, north_m=-33.25, depth_m=5.0),
                position_target_local_ned(target_system=1, target_component=1, east_m=120.5, north_m=-33.25, depth_m=5.0)):
        [feedback] = ap.handle(parsed(msg, 255, 191), 0.0)
        assert ap.target is not None
        assert (ap.target.east_m, ap.target.north_m, ap.target.depth_m) == pytest.approx((120.5, -33.25, 5.0), abs=0.01)
        conf = TargetConfirmation(tolerance_m=1.0, timeout_s=5.0)
        conf.sent(10.0, 120.5, -33.25, 5.0)
        assert conf.status(11.0) == "pending"
        [fb] = decode(feedback, t=11.0)
        assert isinstance(fb, PositionTargetFeedback)
        assert conf.feedback(fb) and conf.status(11.0) == "accepted"
        conf.sent(12.0, 0.0, 0.0, 5.0)
        assert not conf.feedback(fb) and conf.status(20.0) == "timeout"
    ap.mode = "MANUAL"
    ap.target = None
    assert ap.handle(parsed(position_target_local_ned(target_system=1, target_component=1, east_m=1, north_m=2,
                                                      depth_m=3), 255, 191), 0.0) == []
    assert ap.target is None  # ArduPilot ignores targets outside GUIDED


def run_upload(upload: MissionUpload, ap: SimulatedAutopilot | None, *, lose: frozenset[int] = frozenset(),
               t_step: float = 0.5, steps: int = 60) -> MissionUpload:
    """Run the protocol between ``upload`` and ``ap`` (None: nobody answers); drop the k-th message sent."""
    dec = make_decoder(strict=True)
    sent = 0
    outbox = upload.start(0.0)
    t = 0.0
    for _ in range(steps):
        replies: list[Any] = []
        for msg in outbox:
            sent += 1
            if ap is not None and sent not in lose:
                replies += ap.handle(parsed(msg, 255, 191), t)
        outbox = []
        for reply in replies:
            for ev in dec.decode(parsed(reply, 1, 1), t):
                if isinstance(ev, MissionEvent):
                    outbox += upload.on_event(ev, t)
        if upload.state != "sending":
            break
        t += t_step
        outbox += upload.poll(t)
    return upload


def test_mission_upload_follows_the_protocol_and_is_acked() -> None:
    ap = SimulatedAutopilot(small_config(), "auv1", MavsimConfig(), np.random.default_rng(1))
    wps = [MissionWaypoint(100.0, -100.0, 5.0), MissionWaypoint(200.0, -100.0, 5.0), MissionWaypoint(200.0, -150.0, 0.0)]
    items = mission_items(FRAME, wps, target_system=1, target_component=1)
    upload = run_upload(MissionUpload(items, target_system=1, target_component=1), ap, lose=frozenset({3}))  # item 1 lost once
    assert upload.state == "accepted" and upload.result == mavlink.MAV_MISSION_ACCEPTED
    assert upload.requested == {0, 1, 2, 3}
    assert len(ap.mission) == 4
    wp = ap._waypoint(3)
    assert wp is not None and (wp.east_m, wp.north_m, wp.depth_m) == pytest.approx((200.0, -150.0, 0.0), abs=0.02)


def test_mission_upload_without_answers_fails_after_retries() -> None:
    items = mission_items(FRAME, [MissionWaypoint(1.0, 2.0, 3.0)], target_system=1, target_component=1)
    upload = run_upload(MissionUpload(items, target_system=1, target_component=1, timeout_s=1.0, retries=3), None)
    assert upload.state == "failed"
    ack = MissionEvent(t_s=0.0, kind="ack", seq=-1, result=mavlink.MAV_MISSION_NO_SPACE)
    up2 = MissionUpload(items, target_system=1, target_component=1)
    up2.start(0.0)
    up2.on_event(ack, 0.1)
    assert up2.state == "rejected" and up2.result == mavlink.MAV_MISSION_NO_SPACE


def test_the_autopilot_flies_an_uploaded_mission_in_auto() -> None:
    ap = SimulatedAutopilot(small_config(), "auv1", MavsimConfig(), np.random.default_rng(2))
    tr = ap.sim.truth
    wps = [MissionWaypoint(tr.east_m + 30.0, tr.north_m, 5.0), MissionWaypoint(tr.east_m + 30.0, tr.north_m - 30.0, 5.0)]
    run_upload(MissionUpload(mission_items(FRAME, wps, target_system=1, target_component=1), target_system=1,
                             target_component=1), ap)
    ap.armed = True
    ap._set_mode(ap._modes["AUTO"])
    reached = []
    for _ in range(900):
        reached += [m.seq for m in ap.step(0.0) if m.get_type() == "MISSION_ITEM_REACHED"]
        if ap.mission_done:
            break
    assert reached == [1, 2] and ap.mission_done


# ---------------------------------------------------------------------------------------------- the driver, in memory


class MemoryTransport:
    """An in-memory ByteLink: the test pushes bytes in and reads what the driver sent."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # guards inbox and sent
        self.inbox: deque[Chunk] = deque()
        self.sent: list[bytes] = []
        self.closed = False

    def push(self, data: bytes, stream: int = 0) -> None:
        with self._lock:
            self.inbox.append(Chunk(data, stream))

    def recv(self, timeout_s: float) -> list[Chunk]:
        with self._lock:
            out = list(self.inbox)
            self.inbox.clear()
        if not out:
            time.sleep(min(timeout_s, 0.005))
        return out

    def send(self, data: bytes) -> None:
        with self._lock:
            self.sent.append(data)

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        self.closed = True

    def sent_types(self) -> list[str]:
        codec = MavlinkCodec(1, 1)
        with self._lock:
            data = list(self.sent)
        return [m.get_type() for d in data for m in codec.parse(Chunk(d, 0))]


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0, *, step: Callable[[], object] | None = None) -> None:
    """Until ``cond()`` (calling ``step()`` before each check), or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if step is not None:
            step()
        if cond():
            return
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


class FakeWall:
    """A wall clock the test moves (the watchdog's clock)."""

    def __init__(self, t_s: float = 1000.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def test_driver_stops_guidance_while_the_link_is_lost_and_recovers() -> None:
    clock = SimClock(100.0)
    wall = FakeWall()
    link = MemoryTransport()
    tx = MavlinkCodec(1, 1)
    hb = mavlink.MAVLink_heartbeat_message(12, 3, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4, 3)
    drv = MavlinkLink(MavlinkDriverConfig(heartbeat_timeout_s=3.0), clock=clock, keyframe_s=1.0, gps_sigma_m=1.7,
                        transport=link, wall_clock=wall)
    events: list[LinkEvent] = []
    with drv:
        assert drv.link_state == "waiting"
        assert not drv.send_position_target(1.0, 2.0, 3.0)
        link.push(tx.encode(hb) + tx.encode(attitude(5_000)))
        collect = lambda: events.extend(drv.poll(0.01).events)  # noqa: E731
        wait_for(lambda: drv.vehicle is not None, step=collect)
        assert drv.link_state == "connected" and drv.vehicle is not None and drv.vehicle.mode == "GUIDED"
        assert drv.send_position_target(10.0, 20.0, 5.0) and drv.target_status == "pending"
        assert drv.set_mode("AUTO") and drv.arm(True)
        clock.advance_to(160.0)  # a minute of mission time (3 wall s at 20x) is not a lost link...
        wall.t_s += 2.5
        time.sleep(0.2)
        assert drv.link_state == "connected"
        wall.t_s += 1.0  # ...3.5 wall s without a heartbeat is
        wait_for(lambda: drv.link_state == "lost")
        events += drv.poll().events
        assert events[-1].kind == "lost" and events[-1].t_s >= 160.0  # stamped on the agent's clock
        assert not drv.send_position_target(10.0, 20.0, 5.0) and not drv.arm(True)
        clock.advance_to(170.0)
        wall.t_s += 5.0
        link.push(tx.encode(hb))
        wait_for(lambda: drv.link_state == "recovered")
        # The autopilot rebooted meanwhile: its boot clock restarted.
        for k in range(4):
            clock.advance_to(170.1 + 0.1 * k)
            link.push(tx.encode(attitude(200 + 100 * k)))
            time.sleep(0.02)
        wait_for(lambda: any(e.kind == "reboot" for e in events), step=collect)
        stats = drv.stats()
    assert [e.kind for e in events] == ["connected", "lost", "recovered", "reboot"]
    assert stats["link"] == {"state": "recovered", "heartbeats": 2, "losses": 1, "reboots": 1}
    assert stats["driver"]["guidance_suppressed"] == 3 and stats["rejected"] == {}
    types = link.sent_types()
    assert types.count("SET_POSITION_TARGET_GLOBAL_INT") == 1 and types.count("COMMAND_LONG") == 2
    assert "HEARTBEAT" in types and link.closed


def test_the_clock_mappings_jitter_tolerance_is_wall_seconds_at_the_clocks_time_scale() -> None:
    """At 20x a 0.2 wall s stall of the reader delivers samples 4 agent s late: jitter, not a reboot."""
    cfg = MavlinkDriverConfig(clock_tolerance_s=2.0)
    fast = MavlinkLink(cfg, clock=ScaledClock(20.0), keyframe_s=1.0, gps_sigma_m=1.7, transport=MemoryTransport())
    real = MavlinkLink(cfg, clock=ScaledClock(1.0), keyframe_s=1.0, gps_sigma_m=1.7, transport=MemoryTransport())
    sim = MavlinkLink(cfg, clock=SimClock(), keyframe_s=1.0, gps_sigma_m=1.7, transport=MemoryTransport())
    assert fast.decoder.config.clock_tolerance_s == 40.0
    assert real.decoder.config.clock_tolerance_s == sim.decoder.config.clock_tolerance_s == 2.0
    assert fast.config.clock_tolerance_s == 2.0  # the driver's own config is what was given


def test_driver_reraises_strict_rejections_from_its_reader_thread() -> None:
    link = MemoryTransport()
    drv = MavlinkLink(MavlinkDriverConfig(), clock=SimClock(), keyframe_s=1.0, gps_sigma_m=1.7, transport=link,
                        rejections=RejectionCounter("strict", strict=True))
    with drv:
        link.push(MavlinkCodec(7, 1).encode(attitude(100)))
        with pytest.raises(RejectedInput, match="other_system"):
            wait_for(lambda: False, timeout_s=2.0, step=lambda: drv.poll(0.01))


def test_driver_config_is_validated() -> None:
    with pytest.raises(ConfigError, match=r"mavlink\.endpoint"):
        MavlinkDriverConfig(endpoint="serial:/dev/ttyUSB0").validated()
    with pytest.raises(ConfigError, match=r"mavlink\.system_id must be an integer in"):
        MavlinkDriverConfig(system_id=0).validated()
    with pytest.raises(ConfigError, match=r"mavlink\.endpoint must be udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT, "
                                          r"got 'tcpin:0\.0\.0\.0:5760'"):
        MavlinkDriverConfig(endpoint="tcpin:0.0.0.0:5760").validated()
    assert parse_endpoint("udpin:0.0.0.0:14550").port == 14550


# ---------------------------------------------------------------------------------------------- fuzz

FUZZ_RANDOM_BYTES = 6_000_000
FUZZ_MUTATED_BYTES = 5_000_000


def _random_float(rng: np.random.Generator) -> float:
    r = rng.random()
    if r < 0.05:
        return math.nan
    if r < 0.08:
        return math.inf * (1 if rng.random() < 0.5 else -1)
    if r < 0.15:
        return float(rng.normal() * 1e30)
    if r < 0.3:
        return 0.0
    return float(rng.normal() * 10.0 ** rng.integers(-2, 6))


def _random_message(rng: np.random.Generator) -> Any:
    f = lambda: _random_float(rng)  # noqa: E731
    i = lambda hi: int(rng.integers(0, hi))  # noqa: E731
    near = lambda base: int(base + rng.normal() * 10.0 ** rng.integers(1, 11))  # noqa: E731
    lat = lambda: int(np.clip(near(LAT0_E7), -2**31, 2**31 - 1))  # noqa: E731
    lon = lambda: int(np.clip(near(LON0_E7), -2**31, 2**31 - 1))  # noqa: E731
    boot_ms = lambda: i(2**32) if rng.random() < 0.2 else i(10_000_000)  # noqa: E731
    makers = [
        lambda: mavlink.MAVLink_heartbeat_message(i(50), i(20), i(256), i(40), i(9), 3),
        lambda: mavlink.MAVLink_attitude_message(boot_ms(), f(), f(), f(), f(), f(), f()),
        lambda: mavlink.MAVLink_vision_position_delta_message(i(2**63), i(2**40) if rng.random() < 0.3 else i(2_000_000),
                                                              [f(), f(), f()], [f(), f(), f()], f()),
        lambda: mavlink.MAVLink_vision_speed_estimate_message(i(2**63), f(), f(), f()),
        lambda: mavlink.MAVLink_gps_raw_int_message(i(2**63), i(8), lat(), lon(), i(2**31), i(2**16), i(2**16),
                                                    i(2**16), i(2**16), i(256), 0, i(2**32)),
        lambda: mavlink.MAVLink_global_position_int_message(boot_ms(), lat(), lon(), i(2**31) - 2**30,
                                                            i(2**31) - 2**30, i(2**16) - 2**15, i(2**16) - 2**15,
                                                            i(2**16) - 2**15, i(2**16)),
        lambda: mavlink.MAVLink_scaled_pressure2_message(boot_ms(), f(), f(), i(2**15), 0),
        lambda: mavlink.MAVLink_position_target_global_int_message(boot_ms(), i(20), i(2**16), lat(), lon(), f(), f(),
                                                                   f(), f(), f(), f(), f(), f(), f()),
        lambda: mavlink.MAVLink_position_target_local_ned_message(boot_ms(), i(20), i(2**16), f(), f(), f(), f(), f(),
                                                                  f(), f(), f(), f(), f(), f()),
        lambda: mavlink.MAVLink_mission_request_int_message(i(256), i(256), i(2**16), i(4)),
        lambda: mavlink.MAVLink_mission_ack_message(i(256), i(256), i(256), i(4)),
        lambda: mavlink.MAVLink_command_ack_message(i(2**16), i(256), 0, 0, i(256), i(256)),
        lambda: mavlink.MAVLink_system_time_message(i(2**63), boot_ms()),
        lambda: mavlink.MAVLink_local_position_ned_message(boot_ms(), f(), f(), f(), f(), f(), f()),
    ]
    return makers[i(len(makers))]()


def _corrupt_fields(msg: Any, rng: np.random.Generator) -> Any:
    """The same message with one float field replaced by NaN, infinity or a huge value (valid CRC)."""
    names = [n for n, t in zip(msg.fieldnames, msg.fieldtypes, strict=True) if t == "float"]
    if names:
        name = names[int(rng.integers(len(names)))]
        bad = [math.nan, math.inf, -math.inf, 3e38, -1e20][int(rng.integers(5))]
        value = getattr(msg, name)
        setattr(msg, name, [bad] * len(value) if isinstance(value, list) else bad)
    return msg


def _mutated_stream(rng: np.random.Generator, n_bytes: int) -> tuple[bytes, int]:
    """A simulated autopilot's real telemetry interleaved with random-valued messages (some from other
    systems), then field corruption, bit flips, truncations, insertions, duplications and byte replacements.
    Returns the bytes and how many frames went in."""
    ap = SimulatedAutopilot(small_config(), "auv1", MavsimConfig(), np.random.default_rng(5))
    ap.armed, ap.mode = True, "GUIDED"
    ap.handle(parsed(position_target_global(FRAME, target_system=1, target_component=1, east_m=2000.0,
                                            north_m=-500.0, depth_m=5.0), 255, 191), 0.0)
    codecs = {s: MavlinkCodec(s, 1) for s in (1, 2, 255)}
    out = bytearray()
    frames = 0
    telemetry: deque[Any] = deque()
    while len(out) < n_bytes:
        if rng.random() < 0.5:
            if not telemetry:
                telemetry.extend(ap.step(0.0))
            msg, sysid = telemetry.popleft(), 1
            if rng.random() < 0.05:
                msg = _corrupt_fields(msg, rng)
        else:
            msg, sysid = _random_message(rng), (1 if rng.random() < 0.85 else int(rng.choice([2, 255])))
        frame = bytearray(codecs[sysid].encode(msg))
        frames += 1
        r = rng.random()
        if r < 0.5:
            pass
        elif r < 0.65:
            for _ in range(int(rng.integers(1, 4))):
                frame[int(rng.integers(len(frame)))] ^= 1 << int(rng.integers(8))
        elif r < 0.75:
            frame = frame[: int(rng.integers(1, len(frame)))]
        elif r < 0.85:
            pos = int(rng.integers(len(frame)))
            frame[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 32)), dtype=np.uint8).tobytes()
        elif r < 0.92:
            frame = frame + frame
        else:
            frame[int(rng.integers(len(frame)))] = int(rng.integers(256))
        out += frame
    return bytes(out), frames


def test_fuzz_random_and_mutated_bytes_never_crash_nor_reach_the_frames_as_nan() -> None:
    rng = np.random.default_rng(20240607)
    random_bytes = rng.integers(0, 256, FUZZ_RANDOM_BYTES, dtype=np.uint8).tobytes()
    mutated, frames_in = _mutated_stream(rng, FUZZ_MUTATED_BYTES)
    rejections = RejectionCounter("fuzz", strict=False)
    dec = MavlinkDecoder(MavlinkDriverConfig(), rejections=rejections)
    acc = KeyframeAccumulator(keyframe_s=1.0, gps_sigma_m=1.7, rejections=RejectionCounter("fuzz kf", strict=False))
    codec = MavlinkCodec(255, 191)
    kinds: Counter[str] = Counter()
    keyframes: list[Keyframe] = []
    t = 0.0
    fed = 0
    for stream, data in enumerate((random_bytes, mutated)):
        pos = 0
        while pos < len(data):
            n = int(rng.integers(1, 4096))
            msgs = codec.parse(Chunk(data[pos:pos + n], stream))
            pos += n
            fed += n
            t += 0.002 * n / 40  # about one message of 40 bytes every 2 ms
            for m in msgs:
                mtype = m.get_type()
                kinds["bad_data" if mtype == "BAD_DATA" else "unknown" if mtype.startswith("UNKNOWN_") else "valid"] += 1
                for r in dec.decode(m, t):
                    keyframes.extend(acc.add(r))
    assert fed >= 10_000_000
    for kf in keyframes:
        f = kf.frame
        values = [f.t_s, f.dt_s, *f.dvl_body_mps, f.compass_heading_rad, f.depth_m]
        if f.gps is not None:
            values += [f.gps.east_m, f.gps.north_m]
        assert all(math.isfinite(v) for v in values)
    counts = rejections.as_dict()
    print(f"\nfuzz: {fed} bytes ({len(random_bytes)} random, {len(mutated)} from {frames_in} mutated frames); "
          f"{sum(kinds.values())} messages parsed {dict(kinds)}; {dec.messages} decoded into readings; "
          f"{len(keyframes)} keyframes; rejected {rejections.total}: {counts}; ignored {dict(dec.ignored)}; "
          f"keyframe rejections {acc.rejections.as_dict()}")
    assert counts["bad_frame"] > 10_000 and counts["other_system"] > 100 and counts["nonfinite"] > 100
    for reason in ("speed_absurd", "position_too_far", "angle_out_of_range", "dvl_dt_out_of_range",
                   "depth_out_of_range", "lat_lon_out_of_range"):
        assert counts.get(reason, 0) > 0, reason
    assert dec.messages > 10_000 and len(keyframes) > 100 and acc.rejections.total == 0
