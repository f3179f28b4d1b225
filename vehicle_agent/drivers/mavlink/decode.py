"""MAVLink messages from an autopilot -> typed readings on the agent's clock, with bad input rejected.

:class:`MavlinkDecoder` takes pymavlink message objects (already parsed from bytes) and returns
:data:`Reading` values: HEARTBEAT (mode, armed, vehicle type), ATTITUDE (compass heading),
VISION_POSITION_DELTA / VISION_SPEED_ESTIMATE (DVL), GPS_RAW_INT, GLOBAL_POSITION_INT, SCALED_PRESSURE*
(depth), POSITION_TARGET_* (guidance feedback), the mission protocol and COMMAND_ACK.

Conventions:

* **Frames.** Local frame x east, y north (m) around the configured geodetic origin, through pymap3d
  (:class:`fleet.geodetic.LocalGeodeticFrame`); compass heading clockwise from north in [0, 2 pi); body
  frame x forward, y left. MAVLink is NED / FRD: each conversion carries one comment where it happens.
* **Depth.** Positive down (m). From ``GLOBAL_POSITION_INT.relative_alt`` (depth = -relative_alt) or from
  ``SCALED_PRESSURE*.press_abs``: depth = (p - p_surface) / (rho g) with p_surface =
  ``surface_pressure_hpa`` (1013.25 hPa, the standard atmosphere, by default; ArduSub calibrates its own
  at boot), rho = ``water_density_kg_m3`` (1025 kg/m^3, sea water, by default; 1000 for fresh water) and
  g = 9.80665 m/s^2. ArduSub reports its external (Bar30) sensor as SCALED_PRESSURE2.
* **Time.** Every reading's ``t_s`` is on the agent's clock (mission time, s). The sender's timestamps
  (``time_boot_ms``, ``time_usec``) go through one :class:`~vehicle_agent.drivers.mavlink.clock_sync.ClockSync` per sender
  component (and per epoch: a ``time_usec`` above 10^9 s is Unix time, kept apart from boot time).
  A timestamp of 0 (unknown) and messages without one (HEARTBEAT, mission protocol) take the receive time.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal

from fleet.errors import NonFiniteReading
from fleet.geodetic import LocalGeodeticFrame
from fleet.mavlink.codec import mavlink, mavutil
from fleet.mavlink.config import DepthSource, MavlinkDriverConfig, TargetFrame
from fleet.rejections import RejectionCounter
from vehicle_agent.drivers.mavlink.clock_sync import ClockSync

__all__ = [
    "GRAVITY_MPS2",
    "Attitude",
    "CommandAck",
    "Depth",
    "DvlDelta",
    "DvlVelocity",
    "GlobalPosition",
    "GpsReading",
    "Heartbeat",
    "MavlinkDecoder",
    "MissionEvent",
    "PositionTargetFeedback",
    "Reading",
    "Reboot",
    "depth_from_pressure",
    "mode_name",
]

_log = logging.getLogger(__name__)

GRAVITY_MPS2: Final = 9.80665
_TWO_PI: Final = 2.0 * math.pi
_UNIX_EPOCH_THRESHOLD_S: Final = 1e9  # a remote time above this (31 years) is Unix time, not boot time
_UINT16_UNKNOWN: Final = 65535
_POS_IGNORE: Final = 0b0000_0000_0111  # POSITION_TARGET_TYPEMASK x, y, z ignore bits


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT of one component of the vehicle.

    Attributes:
        t_s: receive time (agent s).
        component_id: sender's component.
        vehicle_type: MAV_TYPE (12 submarine, 11 surface boat, 10 rover, ...).
        autopilot: MAV_AUTOPILOT (3 ArduPilot, 8 none: not an autopilot).
        mode: the custom mode's name for the vehicle type (``GUIDED``, ``AUTO``, ...), or ``MODE(n)``.
        custom_mode: the custom mode number.
        armed: MAV_MODE_FLAG_SAFETY_ARMED.
        system_status: MAV_STATE.
    """

    t_s: float
    component_id: int
    vehicle_type: int
    autopilot: int
    mode: str
    custom_mode: int
    armed: bool
    system_status: int


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: the AHRS heading. ``heading_rad`` clockwise from north in [0, 2 pi)."""

    t_s: float
    heading_rad: float
    roll_rad: float
    pitch_rad: float


@dataclass(frozen=True, slots=True)
class DvlDelta:
    """VISION_POSITION_DELTA: the DVL's displacement over ``dt_s`` ending at ``t_s``.

    The displacement is in the body frame at the *end* of the interval (as MAVLink defines it), x forward,
    y left, z down (m). ``confidence_pct`` in [0, 100].
    """

    t_s: float
    dt_s: float
    forward_m: float
    left_m: float
    down_m: float
    confidence_pct: float


@dataclass(frozen=True, slots=True)
class DvlVelocity:
    """VISION_SPEED_ESTIMATE: velocity over ground in the local frame (m/s), at ``t_s``."""

    t_s: float
    east_mps: float
    north_mps: float
    down_mps: float


@dataclass(frozen=True, slots=True)
class GpsReading:
    """GPS_RAW_INT. ``position_m`` is local ``(east_m, north_m)`` when ``fix_type`` >= 3, else None.

    ``h_acc_m`` is the receiver's horizontal accuracy (m), None when not reported.
    """

    t_s: float
    fix_type: int
    satellites: int
    position_m: tuple[float, float] | None
    h_acc_m: float | None


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: the autopilot's fused estimate, local frame.

    ``heading_rad`` is None when the autopilot reports it unknown.
    """

    t_s: float
    east_m: float
    north_m: float
    depth_m: float
    vel_east_mps: float
    vel_north_mps: float
    heading_rad: float | None


@dataclass(frozen=True, slots=True)
class Depth:
    """A depth reading (m, positive down) and the message it came from."""

    t_s: float
    depth_m: float
    source: DepthSource


@dataclass(frozen=True, slots=True)
class PositionTargetFeedback:
    """POSITION_TARGET_GLOBAL_INT or _LOCAL_NED: the target the autopilot is flying to, local frame.

    ``has_position`` is False when the type mask ignores position (a velocity target); the position
    fields are then 0.
    """

    t_s: float
    frame: TargetFrame
    east_m: float
    north_m: float
    depth_m: float
    type_mask: int
    has_position: bool


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """The vehicle's side of the mission protocol.

    ``kind``: ``request`` (MISSION_REQUEST_INT or MISSION_REQUEST; ``seq`` wanted), ``ack`` (MISSION_ACK;
    ``result`` is MAV_MISSION_RESULT), ``current`` (MISSION_CURRENT) or ``reached`` (MISSION_ITEM_REACHED).
    """

    t_s: float
    kind: Literal["request", "ack", "current", "reached"]
    seq: int
    result: int


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: ``result`` is MAV_RESULT (0 accepted)."""

    t_s: float
    command: int
    result: int


@dataclass(frozen=True, slots=True)
class Reboot:
    """A component's clock went backwards (or lost time) and was re-anchored: it rebooted."""

    t_s: float
    component_id: int
    remote_s: float


Reading = (Heartbeat | Attitude | DvlDelta | DvlVelocity | GpsReading | GlobalPosition | Depth
           | PositionTargetFeedback | MissionEvent | CommandAck | Reboot)


def depth_from_pressure(press_abs_hpa: float, *, surface_pressure_hpa: float = 1013.25,
                        water_density_kg_m3: float = 1025.0) -> float:
    """Depth (m, positive down) of an absolute pressure (hPa): (p - p_surface) / (rho g)."""
    return (press_abs_hpa - surface_pressure_hpa) * 100.0 / (water_density_kg_m3 * GRAVITY_MPS2)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def mode_name(vehicle_type: int, base_mode: int, custom_mode: int) -> str:
    """ArduPilot's name of a custom mode for a vehicle type (``GUIDED``), or ``MODE(n)``."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"MODE({custom_mode})"
    names = mavutil.mode_mapping_bynumber(vehicle_type) or {}
    return str(names.get(custom_mode, f"MODE({custom_mode})"))


class MavlinkDecoder:
    """pymavlink messages -> :data:`Reading` values, rejecting bad input (house style 8).

    Rejections (``rejections``, strict under test): ``bad_frame`` (pymavlink BAD_DATA: bad CRC, prefix,
    length), ``unknown_message`` (an id not in the dialect), ``other_system``, ``nonfinite``,
    ``lat_lon_out_of_range``, ``position_too_far``, ``speed_absurd``, ``depth_out_of_range``,
    ``dvl_dt_out_of_range``, ``angle_out_of_range``, ``value_out_of_range``, ``malformed``.
    Not rejections, only counted in :attr:`ignored`: message types this decoder does not use
    (``unhandled``), mission and command messages addressed to someone else (``not_for_us``), our own
    messages echoed back (``own_echo``), fixes without 3D (``gps_no_fix``), timestamps held while a clock
    change is confirmed (``clock_unconfirmed``), and GLOBAL_POSITION_INT without a position (``no_position``).

    Not thread-safe: owned by the one thread that reads the link.
    """

    def __init__(self, config: MavlinkDriverConfig, *, rejections: RejectionCounter | None = None) -> None:
        self.config = config
        self.frame = LocalGeodeticFrame(config.origin_lat_deg, config.origin_lon_deg)
        self.rejections = rejections if rejections is not None else RejectionCounter("mavlink decoder")
        self.ignored: Counter[str] = Counter()
        self.messages = 0
        """Messages decoded into readings."""
        self.lost_messages = 0
        """Gaps in the vehicle's MAVLink sequence numbers (messages lost on the link)."""
        self._clocks: dict[tuple[int, str], ClockSync] = {}
        self._last_seq: dict[int, int] = {}
        self._handlers: dict[str, Callable[[Any, float], list[Reading]]] = {
            "HEARTBEAT": self._heartbeat,
            "ATTITUDE": self._attitude,
            "VISION_POSITION_DELTA": self._vision_position_delta,
            "VISION_SPEED_ESTIMATE": self._vision_speed_estimate,
            "GPS_RAW_INT": self._gps_raw_int,
            "GLOBAL_POSITION_INT": self._global_position_int,
            "SCALED_PRESSURE": self._scaled_pressure,
            "SCALED_PRESSURE2": self._scaled_pressure,
            "SCALED_PRESSURE3": self._scaled_pressure,
            "POSITION_TARGET_GLOBAL_INT": self._position_target_global,
            "POSITION_TARGET_LOCAL_NED": self._position_target_local,
            "MISSION_REQUEST_INT": self._mission_request,
            "MISSION_REQUEST": self._mission_request,
            "MISSION_ACK": self._mission_ack,
            "MISSION_CURRENT": self._mission_current,
            "MISSION_ITEM_REACHED": self._mission_reached,
            "COMMAND_ACK": self._command_ack,
            "SYSTEM_TIME": self._system_time,
        }

    def clock_offset_s(self, component_id: int) -> float | None:
        """agent time - boot time (s) of one component's boot clock, None before its first timestamp."""
        sync = self._clocks.get((component_id, "boot"))
        return None if sync is None else sync.offset_s

    # -------------------------------------------------------------------------------- entry point

    def decode(self, msg: Any, rx_t_s: float) -> list[Reading]:
        """The readings in one message received at agent time ``rx_t_s``; [] when it is rejected or unused."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._reject("bad_frame", f"{getattr(msg, 'reason', '')}")
            return []
        if mtype.startswith("UNKNOWN_"):
            self._reject("unknown_message", mtype)
            return []
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        cfg = self.config
        if sysid == cfg.own_system_id and compid == cfg.own_component_id:
            self.ignored["own_echo"] += 1
            return []
        if sysid != cfg.system_id:
            self._reject("other_system", f"{mtype} from system {sysid}, expected {cfg.system_id}")
            return []
        self._count_sequence(compid, msg.get_seq())
        handler = self._handlers.get(mtype)
        if handler is None:
            self.ignored["unhandled"] += 1
            return []
        try:
            out = handler(msg, rx_t_s)
        except (AttributeError, TypeError, ValueError, OverflowError, IndexError) as exc:  # hostile field values
            self._reject("malformed", f"{mtype}: {exc!r}")
            return []
        if out:
            self.messages += 1
        return out

    def _reject(self, reason: str, detail: str) -> None:
        err = NonFiniteReading(f"MAVLink {detail}") if reason == "nonfinite" else None
        self.rejections.reject(reason, detail, error=err)

    def _count_sequence(self, compid: int, seq: int) -> None:
        last = self._last_seq.get(compid)
        if last is not None:
            gap = (seq - last - 1) % 256
            # A jump of half the sequence space or more is a restarted sender (or reordering), not a loss.
            if gap < 128:
                self.lost_messages += gap
        self._last_seq[compid] = seq

    def _time(self, msg: Any, remote_s: float, rx_t_s: float) -> list[Reading] | float | None:
        """Agent time of a remote timestamp; a Reboot reading list first when the clock re-anchored."""
        if remote_s <= 0.0:
            return rx_t_s  # no timestamp given: take the receive time
        compid = msg.get_srcComponent()
        key = (compid, "unix" if remote_s > _UNIX_EPOCH_THRESHOLD_S else "boot")
        sync = self._clocks.get(key)
        if sync is None:
            sync = self._clocks[key] = ClockSync(tolerance_s=self.config.clock_tolerance_s)
        m = sync.map(remote_s, rx_t_s)
        if m.t_s is None:
            self.ignored["clock_unconfirmed"] += 1
            return None
        if m.event == "reboot":
            _log.warning("component %s of system %s rebooted (its clock restarted at %.1f s)",
                         compid, self.config.system_id, remote_s)
            return [Reboot(t_s=m.t_s, component_id=compid, remote_s=remote_s)]
        if m.event == "jump":
            self.ignored["clock_jump"] += 1
        return m.t_s

    def _stamp(self, msg: Any, remote_s: float, rx_t_s: float) -> tuple[float | None, list[Reading]]:
        r = self._time(msg, remote_s, rx_t_s)
        if isinstance(r, list):
            return r[0].t_s, r
        return r, []

    def _local(self, lat_e7: int, lon_e7: int) -> tuple[float, float] | None:
        if not (-900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000):
            self._reject("lat_lon_out_of_range", f"lat {lat_e7}e-7, lon {lon_e7}e-7")
            return None
        east, north = self.frame.to_local(lat_e7 * 1e-7, lon_e7 * 1e-7)
        if not (_finite(east, north) and math.hypot(east, north) <= self.config.max_range_m):
            self._reject("position_too_far", f"lat {lat_e7}e-7, lon {lon_e7}e-7 is {math.hypot(east, north):.0f} m "
                         f"from the origin")
            return None
        return east, north

    def _depth_ok(self, depth_m: float, what: str) -> bool:
        if not math.isfinite(depth_m):
            self._reject("nonfinite", f"{what} depth {depth_m!r}")
            return False
        if not -5.0 <= depth_m <= 12_000.0:  # above -5 m is a broken sensor or a wrong surface pressure
            self._reject("depth_out_of_range", f"{what} depth {depth_m!r} m")
            return False
        return True

    def _speed_ok(self, speed_mps: float, what: str) -> bool:
        if speed_mps > self.config.max_speed_mps:
            self._reject("speed_absurd", f"{what} speed {speed_mps:.1f} m/s")
            return False
        return True

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.config.own_system_id) or tc not in (0, self.config.own_component_id):
            self.ignored["not_for_us"] += 1
            return False
        return True

    # -------------------------------------------------------------------------------- handlers

    def _heartbeat(self, msg: Any, rx_t_s: float) -> list[Reading]:
        return [Heartbeat(
            t_s=rx_t_s,
            component_id=msg.get_srcComponent(),
            vehicle_type=int(msg.type),
            autopilot=int(msg.autopilot),
            mode=mode_name(int(msg.type), int(msg.base_mode), int(msg.custom_mode)),
            custom_mode=int(msg.custom_mode),
            armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            system_status=int(msg.system_status),
        )]

    def _attitude(self, msg: Any, rx_t_s: float) -> list[Reading]:
        yaw, roll, pitch = float(msg.yaw), float(msg.roll), float(msg.pitch)
        if not _finite(yaw, roll, pitch):
            self._reject("nonfinite", f"ATTITUDE yaw {yaw!r} roll {roll!r} pitch {pitch!r}")
            return []
        if max(abs(yaw), abs(roll), abs(pitch)) > _TWO_PI + 1e-3:
            self._reject("angle_out_of_range", f"ATTITUDE yaw {yaw!r} roll {roll!r} pitch {pitch!r} rad")
            return []
        t, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)
        if t is None:
            return out
        # MAVLink's yaw is about the NED down axis from north, so it already is a compass heading.
        return [*out, Attitude(t_s=t, heading_rad=yaw % _TWO_PI, roll_rad=roll, pitch_rad=pitch)]

    def _vision_position_delta(self, msg: Any, rx_t_s: float) -> list[Reading]:
        pd = [float(v) for v in msg.position_delta]
        conf = float(msg.confidence)
        dt = msg.time_delta_usec * 1e-6
        if not (_finite(*pd, conf) and len(pd) == 3):
            self._reject("nonfinite", f"VISION_POSITION_DELTA {pd!r} confidence {conf!r}")
            return []
        if not 0.0 < dt <= 10.0:
            self._reject("dvl_dt_out_of_range", f"VISION_POSITION_DELTA time_delta {dt!r} s")
            return []
        if not self._speed_ok(math.hypot(pd[0], pd[1], pd[2]) / dt, "VISION_POSITION_DELTA"):
            return []
        if not -1.0 <= conf <= 101.0:
            self._reject("value_out_of_range", f"VISION_POSITION_DELTA confidence {conf!r} %")
            return []
        t, out = self._stamp(msg, msg.time_usec * 1e-6, rx_t_s)
        if t is None:
            return out
        # FRD (x forward, y right, z down) -> the project's body frame (x forward, y left): y flips sign.
        return [*out, DvlDelta(t_s=t, dt_s=dt, forward_m=pd[0], left_m=-pd[1], down_m=pd[2],
                               confidence_pct=min(max(conf, 0.0), 100.0))]

    def _vision_speed_estimate(self, msg: Any, rx_t_s: float) -> list[Reading]:
        vx, vy, vz = float(msg.x), float(msg.y), float(msg.z)
        if not _finite(vx, vy, vz):
            self._reject("nonfinite", f"VISION_SPEED_ESTIMATE {vx!r}, {vy!r}, {vz!r}")
            return []
        if not self._speed_ok(math.hypot(vx, vy, vz), "VISION_SPEED_ESTIMATE"):
            return []
        t, out = self._stamp(msg, msg.usec * 1e-6, rx_t_s)
        if t is None:
            return out
        # Local NED (x north, y east, z down) -> ENU: east = y, north = x.
        return [*out, DvlVelocity(t_s=t, east_mps=vy, north_mps=vx, down_mps=vz)]

    def _gps_raw_int(self, msg: Any, rx_t_s: float) -> list[Reading]:
        fix_type = int(msg.fix_type)
        position: tuple[float, float] | None = None
        h_acc = getattr(msg, "h_acc", 0) or 0
        if fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX:
            if msg.vel != _UINT16_UNKNOWN and not self._speed_ok(msg.vel * 0.01, "GPS_RAW_INT"):
                return []
            position = self._local(int(msg.lat), int(msg.lon))
            if position is None:
                return []
        else:
            self.ignored["gps_no_fix"] += 1
        t, out = self._stamp(msg, msg.time_usec * 1e-6, rx_t_s)
        if t is None:
            return out
        return [*out, GpsReading(t_s=t, fix_type=fix_type, satellites=int(msg.satellites_visible),
                                 position_m=position, h_acc_m=h_acc * 1e-3 if h_acc > 0 else None)]

    def _global_position_int(self, msg: Any, rx_t_s: float) -> list[Reading]:
        # NED velocity (cm/s): vx north, vy east.
        v_north, v_east, v_down = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
        if not self._speed_ok(math.hypot(v_north, v_east, v_down), "GLOBAL_POSITION_INT"):
            return []
        depth = -msg.relative_alt * 1e-3  # relative_alt is up, mm, from home at the surface
        if not self._depth_ok(depth, "GLOBAL_POSITION_INT"):
            return []
        position: tuple[float, float] | None = None
        if msg.lat == 0 and msg.lon == 0:
            self.ignored["no_position"] += 1  # ArduPilot before it has an origin
        else:
            position = self._local(int(msg.lat), int(msg.lon))
            if position is None:
                return []
        heading = None if msg.hdg == _UINT16_UNKNOWN or msg.hdg > 36000 else math.radians(msg.hdg * 0.01) % _TWO_PI
        t, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)
        if t is None:
            return out
        out.append(Depth(t_s=t, depth_m=depth, source="global_position"))
        if position is not None:
            out.append(GlobalPosition(t_s=t, east_m=position[0], north_m=position[1], depth_m=depth,
                                      vel_east_mps=v_east, vel_north_mps=v_north, heading_rad=heading))
        return out

    def _scaled_pressure(self, msg: Any, rx_t_s: float) -> list[Reading]:
        mtype = msg.get_type()
        p = float(msg.press_abs)
        if not math.isfinite(p):
            self._reject("nonfinite", f"{mtype} press_abs {p!r}")
            return []
        depth = depth_from_pressure(p, surface_pressure_hpa=self.config.surface_pressure_hpa,
                                    water_density_kg_m3=self.config.water_density_kg_m3)
        if not self._depth_ok(depth, mtype):
            return []
        t, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)
        if t is None:
            return out
        source: DepthSource = mtype.lower()  # the three SCALED_PRESSURE names
        return [*out, Depth(t_s=t, depth_m=depth, source=source)]

    def _position_target_global(self, msg: Any, rx_t_s: float) -> list[Reading]:
        mask = int(msg.type_mask)
        has_pos = not mask & _POS_IGNORE
        east = north = depth = 0.0
        if has_pos:
            alt = float(msg.alt)
            if not math.isfinite(alt):
                self._reject("nonfinite", f"POSITION_TARGET_GLOBAL_INT alt {alt!r}")
                return []
            pos = self._local(int(msg.lat_int), int(msg.lon_int))
            if pos is None or not self._depth_ok(-alt, "POSITION_TARGET_GLOBAL_INT"):
                return []
            (east, north), depth = pos, -alt
        t, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)
        if t is None:
            return out
        return [*out, PositionTargetFeedback(t_s=t, frame="global", east_m=east, north_m=north, depth_m=depth,
                                             type_mask=mask, has_position=has_pos)]

    def _position_target_local(self, msg: Any, rx_t_s: float) -> list[Reading]:
        mask = int(msg.type_mask)
        has_pos = not mask & _POS_IGNORE
        # LOCAL_NED (x north, y east, z down) -> ENU and depth.
        east, north, depth = (float(msg.y), float(msg.x), float(msg.z)) if has_pos else (0.0, 0.0, 0.0)
        if not _finite(east, north, depth):
            self._reject("nonfinite", f"POSITION_TARGET_LOCAL_NED {north!r}, {east!r}, {depth!r}")
            return []
        if math.hypot(east, north) > self.config.max_range_m:
            self._reject("position_too_far", f"POSITION_TARGET_LOCAL_NED {north!r}, {east!r}")
            return []
        if not self._depth_ok(depth, "POSITION_TARGET_LOCAL_NED"):
            return []
        t, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)
        if t is None:
            return out
        return [*out, PositionTargetFeedback(t_s=t, frame="local_ned", east_m=east, north_m=north, depth_m=depth,
                                             type_mask=mask, has_position=has_pos)]

    def _mission_request(self, msg: Any, rx_t_s: float) -> list[Reading]:
        if not self._for_us(msg) or int(getattr(msg, "mission_type", 0)) != mavlink.MAV_MISSION_TYPE_MISSION:
            return []
        return [MissionEvent(t_s=rx_t_s, kind="request", seq=int(msg.seq), result=0)]

    def _mission_ack(self, msg: Any, rx_t_s: float) -> list[Reading]:
        if not self._for_us(msg) or int(getattr(msg, "mission_type", 0)) != mavlink.MAV_MISSION_TYPE_MISSION:
            return []
        return [MissionEvent(t_s=rx_t_s, kind="ack", seq=-1, result=int(msg.type))]

    def _mission_current(self, msg: Any, rx_t_s: float) -> list[Reading]:
        return [MissionEvent(t_s=rx_t_s, kind="current", seq=int(msg.seq), result=0)]

    def _mission_reached(self, msg: Any, rx_t_s: float) -> list[Reading]:
        return [MissionEvent(t_s=rx_t_s, kind="reached", seq=int(msg.seq), result=0)]

    def _command_ack(self, msg: Any, rx_t_s: float) -> list[Reading]:
        if not self._for_us(msg):
            return []
        return [CommandAck(t_s=rx_t_s, command=int(msg.command), result=int(msg.result))]

    def _system_time(self, msg: Any, rx_t_s: float) -> list[Reading]:
        _, out = self._stamp(msg, msg.time_boot_ms * 1e-3, rx_t_s)  # feeds the clock; no reading of its own
        return out
