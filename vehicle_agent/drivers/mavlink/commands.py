"""Guidance to an ArduPilot autopilot: position targets, mode and arming commands, mission upload.

Pure: functions build pymavlink message objects; :class:`TargetConfirmation` and :class:`MissionUpload`
are state machines fed with decoded readings. Frames: local x east, y north (m) and depth (m, down) in;
MAVLink's NED or geodetic out, converted where marked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

from fleet.geodetic import LocalGeodeticFrame
from fleet.mavlink.codec import mavlink, mavutil
from vehicle_agent.drivers.mavlink.decode import MissionEvent, PositionTargetFeedback

__all__ = [
    "POSITION_ONLY_MASK",
    "MissionState",
    "MissionUpload",
    "MissionWaypoint",
    "TargetConfirmation",
    "TargetStatus",
    "arm_command",
    "change_speed_command",
    "mission_items",
    "position_target_global",
    "position_target_local_ned",
    "set_gps_global_origin",
    "set_mode_command",
]

TargetStatus = Literal["none", "pending", "accepted", "timeout"]
MissionState = Literal["idle", "sending", "accepted", "rejected", "failed"]

# Velocity, acceleration and yaw bits of POSITION_TARGET_TYPEMASK.
_VEL_IGNORE: Final = 0b0000_0011_1000
_ACC_IGNORE: Final = 0b0001_1100_0000
_YAW_IGNORE: Final = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
POSITION_ONLY_MASK: Final = _VEL_IGNORE | _ACC_IGNORE | _YAW_IGNORE
"""type_mask of a position-only setpoint (0x0DF8)."""


def _boot_ms(t: float | None) -> int:
    return 0 if t is None or not math.isfinite(t) else int(min(max(t * 1e3, 0.0), 2**32 - 1))


def position_target_global(frame: LocalGeodeticFrame, *, target_system: int, target_component: int,
                           east_m: float, north_m: float, depth_m: float, time_boot_s: float | None = None) -> Any:
    """SET_POSITION_TARGET_GLOBAL_INT for a local point and depth (position only).

    Altitude is relative to home (at the surface), up: alt = -depth (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT).
    """
    lat, lon = frame.to_geodetic(east_m, north_m)
    return mavlink.MAVLink_set_position_target_global_int_message(
        _boot_ms(time_boot_s), target_system, target_component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        POSITION_ONLY_MASK, round(lat * 1e7), round(lon * 1e7), -depth_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def position_target_local_ned(*, target_system: int, target_component: int, east_m: float, north_m: float,
                              depth_m: float, time_boot_s: float | None = None) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED for a local point and depth (position only).

    The autopilot's LOCAL_NED origin is its EKF origin: this is right only when that equals the local
    frame's origin (send :func:`set_gps_global_origin` to a vehicle without GPS).
    """
    # ENU -> NED: x_ned = north, y_ned = east, z_ned = depth (down).
    return mavlink.MAVLink_set_position_target_local_ned_message(
        _boot_ms(time_boot_s), target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
        north_m, east_m, depth_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def set_gps_global_origin(frame: LocalGeodeticFrame, *, target_system: int) -> Any:
    """SET_GPS_GLOBAL_ORIGIN at the local frame's origin (sea level), so LOCAL_NED targets share our origin."""
    return mavlink.MAVLink_set_gps_global_origin_message(
        target_system, round(frame.origin_lat_deg * 1e7), round(frame.origin_lon_deg * 1e7), 0, 0)


def _command_long(target_system: int, target_component: int, command: int, *params: float) -> Any:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return mavlink.MAVLink_command_long_message(target_system, target_component, command, 0, *p)


def set_mode_command(vehicle_type: int, mode: str, *, target_system: int, target_component: int) -> Any | None:
    """COMMAND_LONG DO_SET_MODE to an ArduPilot mode by name; None when the vehicle type has no such mode."""
    numbers = mavutil.mode_mapping_byname(vehicle_type) or {}
    if mode not in numbers:
        return None
    return _command_long(target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE,
                         float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(numbers[mode]))


def arm_command(armed: bool, *, target_system: int, target_component: int) -> Any:
    """COMMAND_LONG COMPONENT_ARM_DISARM."""
    return _command_long(target_system, target_component, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)


def change_speed_command(speed_mps: float, *, target_system: int, target_component: int) -> Any:
    """COMMAND_LONG DO_CHANGE_SPEED (ground speed, m/s)."""
    return _command_long(target_system, target_component, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, speed_mps, -1.0)


@dataclass(frozen=True, slots=True)
class MissionWaypoint:
    """One waypoint of a mission upload: local point (m), depth (m, down), hold (s), acceptance radius (m)."""

    east_m: float
    north_m: float
    depth_m: float
    hold_s: float = 0.0
    acceptance_radius_m: float = 2.0


def mission_items(frame: LocalGeodeticFrame, waypoints: Sequence[MissionWaypoint], *, target_system: int,
                  target_component: int) -> list[Any]:
    """MISSION_ITEM_INT messages: seq 0 is home at the origin (ArduPilot overwrites it), then the waypoints.

    Waypoints are NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT with altitude -depth (up, from home).
    """
    pts = [MissionWaypoint(0.0, 0.0, 0.0), *waypoints]
    items = []
    for seq, w in enumerate(pts):
        lat, lon = frame.to_geodetic(w.east_m, w.north_m)
        items.append(mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_WAYPOINT,
            0, 1, w.hold_s, w.acceptance_radius_m, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7), -w.depth_m,
            mavlink.MAV_MISSION_TYPE_MISSION))
    return items


class TargetConfirmation:
    """Whether the autopilot took the last position target, from its POSITION_TARGET_* feedback.

    Not thread-safe: owned by the agent's thread.
    """

    def __init__(self, *, tolerance_m: float, timeout_s: float) -> None:
        self.tolerance_m = tolerance_m
        self.timeout_s = timeout_s
        self._target: tuple[float, float, float, float] | None = None  # t_sent, east, north, depth
        self._accepted = False
        self.accepted_count = 0

    def sent(self, t_s: float, east_m: float, north_m: float, depth_m: float) -> None:
        self._target = (t_s, east_m, north_m, depth_m)
        self._accepted = False

    def feedback(self, fb: PositionTargetFeedback) -> bool:
        """True when ``fb`` confirms the last target (the first time)."""
        if self._target is None or self._accepted or not fb.has_position:
            return False
        _, e, n, d = self._target
        if math.hypot(fb.east_m - e, fb.north_m - n) <= self.tolerance_m and abs(fb.depth_m - d) <= self.tolerance_m:
            self._accepted = True
            self.accepted_count += 1
            return True
        return False

    def status(self, t_s: float) -> TargetStatus:
        if self._target is None:
            return "none"
        if self._accepted:
            return "accepted"
        return "timeout" if t_s - self._target[0] > self.timeout_s else "pending"


class MissionUpload:
    """The sending side of the MAVLink mission protocol, as a state machine::

        idle --start--> sending (MISSION_COUNT) --MISSION_REQUEST_INT seq--> MISSION_ITEM_INT seq ...
             --MISSION_ACK accepted--> accepted      --MISSION_ACK error--> rejected
             --no request or ack for timeout_s, ``retries`` times (resending the last message)--> failed

    Times are whatever monotonic clock the caller uses consistently (the driver uses wall time: the
    protocol is the autopilot's, which runs in real time).
    """

    def __init__(self, items: Sequence[Any], *, target_system: int, target_component: int,
                 timeout_s: float = 1.5, retries: int = 5) -> None:
        if not items:
            raise ValueError("a mission upload needs at least one item")
        self.items = list(items)
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.state: MissionState = "idle"
        self.result: int | None = None
        self.requested: set[int] = set()
        self._last_sent: Any = None
        self._last_t = 0.0
        self._tries = 0

    def start(self, t_s: float) -> list[Any]:
        self.state = "sending"
        self._tries = 0
        msg = mavlink.MAVLink_mission_count_message(self.target_system, self.target_component, len(self.items),
                                                    mavlink.MAV_MISSION_TYPE_MISSION)
        return self._send(msg, t_s)

    def _send(self, msg: Any, t_s: float) -> list[Any]:
        self._last_sent, self._last_t = msg, t_s
        return [msg]

    def on_event(self, ev: MissionEvent, t_s: float) -> list[Any]:
        """Messages to send in reply to the vehicle's ``ev``."""
        if self.state != "sending":
            return []
        if ev.kind == "request":
            if not 0 <= ev.seq < len(self.items):
                return []
            self.requested.add(ev.seq)
            self._tries = 0
            return self._send(self.items[ev.seq], t_s)
        if ev.kind == "ack":
            self.result = ev.result
            self.state = "accepted" if ev.result == mavlink.MAV_MISSION_ACCEPTED else "rejected"
        return []

    def poll(self, t_s: float) -> list[Any]:
        """Resend on timeout; fail after ``retries``."""
        if self.state != "sending" or t_s - self._last_t < self.timeout_s:
            return []
        self._tries += 1
        if self._tries > self.retries:
            self.state = "failed"
            return []
        return self._send(self._last_sent, t_s)
