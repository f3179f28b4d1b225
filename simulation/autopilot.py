"""The autopilot of the MAVLink vehicle simulator: ArduSub-like modes, guidance, mission and telemetry
around one :class:`~simulation.vehicle.VehicleSimulator`. Pure: messages in, messages out; the sockets,
the time scale and the command line are in :mod:`simulation.mavsim_process`, which describes the behaviour.

Frames: the simulator's local frame (x east, y north, m) around the geodetic origin; MAVLink's NED,
FRD and geodetic values are converted where marked.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from fleet.config import Config
from fleet.errors import ConfigError
from fleet.geodetic import DEFAULT_SIM_ORIGIN_DEG, LocalGeodeticFrame
from fleet.mavlink.codec import mavlink, mavutil
from simulation.vehicle import AT_SURFACE_DEPTH_M, HelmCommand, TruthState, VehicleSimulator
from vehicle_agent.beliefs import heading_from_yaw, wrap_angle

__all__ = ["MavsimConfig", "SimulatedAutopilot", "VehicleKind", "mission_from_state"]

VehicleKind = Literal["sub", "rover"]
_MAV_TYPES: Final = {"sub": mavlink.MAV_TYPE_SUBMARINE, "rover": mavlink.MAV_TYPE_SURFACE_BOAT}
_DEFAULT_MODE: Final = {"sub": "MANUAL", "rover": "HOLD"}
_GRAVITY_MPS2: Final = 9.80665
_VELOCITY_TARGET_TIMEOUT_S: Final = 3.0  # ArduPilot's GUIDED velocity timeout
_POS_IGNORE: Final = 0b111
_VEL_IGNORE: Final = 0b111000
_GLOBAL_FRAMES: Final = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
_MISSION_TIMEOUT_S: Final = 2.0  # wall s without the next item before a request is repeated
_MISSION_RETRIES: Final = 5


@dataclass(frozen=True, kw_only=True)
class MavsimConfig:
    """The simulated autopilot.

    Attributes:
        system_id, component_id: its MAVLink ids.
        vehicle: ``sub`` (ArduSub, MAV_TYPE_SUBMARINE) or ``rover`` (ArduRover boat).
        origin_lat_deg, origin_lon_deg: geodetic origin of the local frame (deg).
        step_s: simulation step, also the DVL period (simulated s).
        keyframe_s: the agent's keyframe interval, for the DVL noise scaling (s).
        heartbeat_period_s: between HEARTBEATs (simulated s).
        water_density_kg_m3, surface_pressure_hpa: for SCALED_PRESSURE2.
        arrival_radius_m: smallest radius within which a target or waypoint is reached (m); never less than
            1.2 minimum turn radii, which a unicycle cannot get inside of.
    """

    system_id: int = 1
    component_id: int = 1
    vehicle: VehicleKind = "sub"
    origin_lat_deg: float = DEFAULT_SIM_ORIGIN_DEG[0]
    origin_lon_deg: float = DEFAULT_SIM_ORIGIN_DEG[1]
    step_s: float = 0.2
    keyframe_s: float = 1.0
    heartbeat_period_s: float = 1.0
    water_density_kg_m3: float = 1025.0
    surface_pressure_hpa: float = 1013.25
    arrival_radius_m: float = 3.0


@dataclass
class _Target:
    kind: Literal["position", "velocity"]
    east_m: float
    north_m: float
    depth_m: float
    frame: Literal["global", "local_ned"]
    set_at_s: float  # simulated time
    yaw_rad: float = 0.0
    speed_mps: float = 0.0


@dataclass
class _Waypoint:
    seq: int
    command: int
    east_m: float
    north_m: float
    depth_m: float
    acceptance_m: float


@dataclass
class _Receiving:
    """An incoming mission upload."""

    count: int
    partner: tuple[int, int]
    items: list[Any]
    last_wall_s: float
    tries: int = 0


class SimulatedAutopilot:
    """The autopilot's state machine around one :class:`VehicleSimulator`. Pure: messages in, messages out.

    Not thread-safe: owned by the server's thread.

    Args:
        cfg: the mission config (vehicle, noise, current, planner.gps_fix_interval_s).
        vehicle_name: which of ``cfg.vehicles``.
        sim_cfg: the autopilot's settings.
        rng: the simulator's randomness.
        start: truth to resume from (a restart), else the vehicle's configured start, the true position and
            compass error drawn from the estimator's prior as the in-process runner draws them
            (:meth:`VehicleSimulator.from_config`).
        mission: stored mission items to resume with (MISSION_ITEM_INT messages).
        t0_s: the simulated time of a fresh start (s; a resumed one continues ``start.t_s``).
        start_error: draw a fresh start's true position and compass error from the estimator's prior
            (False: exactly the configured start and no compass error at t0).
    """

    def __init__(self, cfg: Config, vehicle_name: str, sim_cfg: MavsimConfig, rng: np.random.Generator, *,
                 start: TruthState | None = None, mission: Sequence[Any] = (), t0_s: float = 0.0,
                 start_error: bool = True) -> None:
        if vehicle_name not in cfg.vehicles:
            raise ConfigError(f"vehicle {vehicle_name!r} is not in the config (vehicles: {', '.join(cfg.vehicles)})")
        self.cfg = cfg
        self.sim_cfg = sim_cfg
        self.name = vehicle_name
        self.frame = LocalGeodeticFrame(sim_cfg.origin_lat_deg, sim_cfg.origin_lon_deg)
        vehicle = cfg.vehicles[vehicle_name]
        kwargs: dict[str, float] = {"t0_s": t0_s}
        if start_error:
            kwargs |= {"start_position_sigma_m": cfg.estimator.prior_sigma_m,
                       "start_compass_sigma_deg": cfg.estimator.prior_sigma_deg}
        if start is not None:
            vehicle = dataclasses.replace(vehicle, start_east_m=start.east_m, start_north_m=start.north_m,
                                          start_heading_deg=math.degrees(heading_from_yaw(start.yaw_rad)))
            kwargs = {"t0_s": start.t_s, "start_depth_m": start.depth_m, "start_speed_mps": start.speed_mps}
        self.vehicle = vehicle
        # Per-step DVL noise whose keyframe average has the configured standard deviation.
        noise = dataclasses.replace(
            cfg.noise, dvl_sigma_mps=cfg.noise.dvl_sigma_mps * math.sqrt(sim_cfg.keyframe_s / sim_cfg.step_s))
        self.sim = VehicleSimulator(vehicle, noise, cfg.current, cfg.planner.gps_fix_interval_s, rng, **kwargs)
        self.mav_type = _MAV_TYPES[sim_cfg.vehicle]
        self._modes: dict[str, int] = dict(mavutil.mode_mapping_byname(self.mav_type) or {})
        self.mode = _DEFAULT_MODE[sim_cfg.vehicle]
        self.armed = False
        self.cruise_mps = vehicle.speed_mps
        self.target: _Target | None = None
        self.mission: list[Any] = list(mission)
        self.current_seq = 0
        self.mission_done = False
        self._receiving: _Receiving | None = None
        self._t_boot0 = self.sim.truth.t_s
        self._next_heartbeat = self._t_boot0
        self._next_slow = self._t_boot0
        self._surface = True
        turn_radius = vehicle.speed_mps / math.radians(vehicle.max_turn_rate_dps)
        self._min_radius_m = max(sim_cfg.arrival_radius_m, 1.2 * turn_radius)
        self.commands_handled = 0

    # -------------------------------------------------------------------------------- time

    @property
    def boot_s(self) -> float:
        """Time since boot (simulated s)."""
        return self.sim.truth.t_s - self._t_boot0

    def _boot_ms(self) -> int:
        return round(self.boot_s * 1e3)

    def _boot_us(self) -> int:
        return round(self.boot_s * 1e6)

    # -------------------------------------------------------------------------------- commands

    def handle(self, msg: Any, wall_s: float) -> list[Any]:
        """Replies to one received message (``wall_s``: monotonic wall time, for protocol timeouts)."""
        mtype = msg.get_type()
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None or not self._addressed(msg):
            return []
        self.commands_handled += 1
        out: list[Any] = handler(msg, wall_s)
        return out

    def _addressed(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", self.sim_cfg.system_id)
        tc = getattr(msg, "target_component", self.sim_cfg.component_id)
        return ts in (0, self.sim_cfg.system_id) and tc in (0, self.sim_cfg.component_id)

    def _set_mode(self, number: int) -> bool:
        names = {v: k for k, v in self._modes.items()}
        if number not in names:
            return False
        new = names[number]
        if new == "AUTO" and new != self.mode:
            self.current_seq = 1 if len(self.mission) > 1 else 0
            self.mission_done = len(self.mission) <= 1
        if new != "GUIDED":
            self.target = None
        self.mode = new
        return True

    def _ack(self, msg: Any, result: int) -> list[Any]:
        return [mavlink.MAVLink_command_ack_message(int(msg.command), result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent())]

    def _on_set_mode(self, msg: Any, wall_s: float) -> list[Any]:
        self._set_mode(int(msg.custom_mode))
        return []

    def _on_command_long(self, msg: Any, wall_s: float) -> list[Any]:
        cmd = int(msg.command)
        ok, bad = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._ack(msg, ok if math.isfinite(msg.param2) and self._set_mode(int(msg.param2)) else bad)
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
            return self._ack(msg, ok)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(msg.param2) and 0.0 < msg.param2 <= 3.0 * self.vehicle.speed_mps:
                self.cruise_mps = float(msg.param2)
                return self._ack(msg, ok)
            return self._ack(msg, bad)
        return self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)

    def _on_set_position_target_global_int(self, msg: Any, wall_s: float) -> list[Any]:
        if self.mode != "GUIDED" or int(msg.coordinate_frame) not in _GLOBAL_FRAMES:
            return []
        if not int(msg.type_mask) & _POS_IGNORE:
            lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)
            if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt)):
                return []
            east, north = self.frame.to_local(lat, lon)
            self.target = _Target("position", east, north, max(0.0, -alt), "global", self.sim.truth.t_s)
            return [self._target_feedback()]
        return self._velocity_target(msg, "global")

    def _on_set_position_target_local_ned(self, msg: Any, wall_s: float) -> list[Any]:
        frame = int(msg.coordinate_frame)
        if self.mode != "GUIDED" or frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
            return []
        if not int(msg.type_mask) & _POS_IGNORE:
            # NED -> ENU: east = y, north = x, depth = z.
            east, north, depth = float(msg.y), float(msg.x), float(msg.z)
            if not (math.isfinite(east) and math.isfinite(north) and math.isfinite(depth)):
                return []
            if frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
                tr = self.sim.truth
                east, north, depth = east + tr.east_m, north + tr.north_m, depth + tr.depth_m
            self.target = _Target("position", east, north, max(0.0, depth), "local_ned", self.sim.truth.t_s)
            return [self._target_feedback()]
        return self._velocity_target(msg, "local_ned")

    def _velocity_target(self, msg: Any, frame: Literal["global", "local_ned"]) -> list[Any]:
        if int(msg.type_mask) & _VEL_IGNORE == _VEL_IGNORE:
            return []
        vn, ve = float(msg.vx), float(msg.vy)  # NED velocity: vx north, vy east
        if not (math.isfinite(vn) and math.isfinite(ve)):
            return []
        depth = self.target.depth_m if self.target is not None else self.vehicle.depth_m
        self.target = _Target("velocity", 0.0, 0.0, depth, frame, self.sim.truth.t_s,
                              yaw_rad=math.atan2(vn, ve), speed_mps=min(math.hypot(ve, vn), 3.0 * self.vehicle.speed_mps))
        return []

    # -------------------------------------------------------------------------------- mission

    def _mission_ack(self, partner: tuple[int, int], result: int) -> Any:
        return mavlink.MAVLink_mission_ack_message(partner[0], partner[1], result, mavlink.MAV_MISSION_TYPE_MISSION)

    def _request(self, r: _Receiving, wall_s: float) -> Any:
        r.last_wall_s = wall_s
        return mavlink.MAVLink_mission_request_int_message(r.partner[0], r.partner[1], len(r.items),
                                                          mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_mission_count(self, msg: Any, wall_s: float) -> list[Any]:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if int(getattr(msg, "mission_type", 0)) != mavlink.MAV_MISSION_TYPE_MISSION:
            return [self._mission_ack(partner, mavlink.MAV_MISSION_UNSUPPORTED)]
        if int(msg.count) == 0:
            self._store_mission([])
            return [self._mission_ack(partner, mavlink.MAV_MISSION_ACCEPTED)]
        self._receiving = _Receiving(count=int(msg.count), partner=partner, items=[], last_wall_s=wall_s)
        return [self._request(self._receiving, wall_s)]

    def _on_mission_item_int(self, msg: Any, wall_s: float) -> list[Any]:
        r = self._receiving
        if r is None or (msg.get_srcSystem(), msg.get_srcComponent()) != r.partner:
            return []
        if int(msg.seq) != len(r.items):
            return [self._request(r, wall_s)]  # ask again for the one we want
        r.items.append(msg)
        r.tries = 0
        if len(r.items) < r.count:
            return [self._request(r, wall_s)]
        self._receiving = None
        self._store_mission(r.items)
        return [self._mission_ack(r.partner, mavlink.MAV_MISSION_ACCEPTED)]

    def _store_mission(self, items: list[Any]) -> None:
        self.mission = items
        self.current_seq = 1 if len(items) > 1 else 0
        self.mission_done = len(items) <= 1

    def _on_mission_request_list(self, msg: Any, wall_s: float) -> list[Any]:
        return [mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(self.mission),
                                                      mavlink.MAV_MISSION_TYPE_MISSION)]

    def _on_mission_request_int(self, msg: Any, wall_s: float) -> list[Any]:
        seq = int(msg.seq)
        if not 0 <= seq < len(self.mission):
            return [self._mission_ack((msg.get_srcSystem(), msg.get_srcComponent()), mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        item = self.mission[seq]
        return [mavlink.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), seq, item.frame, item.command, int(seq == self.current_seq),
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
            mavlink.MAV_MISSION_TYPE_MISSION)]

    _on_mission_request = _on_mission_request_int

    def _on_mission_clear_all(self, msg: Any, wall_s: float) -> list[Any]:
        self._store_mission([])
        return [self._mission_ack((msg.get_srcSystem(), msg.get_srcComponent()), mavlink.MAV_MISSION_ACCEPTED)]

    def _waypoint(self, seq: int) -> _Waypoint | None:
        item = self.mission[seq]
        if int(item.command) != mavlink.MAV_CMD_NAV_WAYPOINT or int(item.frame) not in _GLOBAL_FRAMES:
            return None
        east, north = self.frame.to_local(item.x * 1e-7, item.y * 1e-7)
        depth = max(0.0, -float(item.z)) if math.isfinite(item.z) else self.vehicle.depth_m
        radius = float(item.param2) if math.isfinite(item.param2) else 0.0
        return _Waypoint(seq, int(item.command), east, north, depth, max(radius, self._min_radius_m))

    def poll(self, wall_s: float) -> list[Any]:
        """Protocol timeouts: repeat a mission request, or give the upload up."""
        r = self._receiving
        if r is None or wall_s - r.last_wall_s < _MISSION_TIMEOUT_S:
            return []
        r.tries += 1
        if r.tries > _MISSION_RETRIES:
            self._receiving = None
            return [self._mission_ack(r.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        return [self._request(r, wall_s)]

    # -------------------------------------------------------------------------------- stepping

    def _steer(self, east_m: float, north_m: float, radius_m: float) -> tuple[float, float, bool]:
        """(yaw, speed, arrived) toward a point."""
        tr = self.sim.truth
        de, dn = east_m - tr.east_m, north_m - tr.north_m
        if math.hypot(de, dn) <= radius_m:
            return tr.yaw_rad, 0.0, True
        return math.atan2(dn, de), self.cruise_mps, False

    def _command(self) -> tuple[HelmCommand, list[Any]]:
        tr = self.sim.truth
        out: list[Any] = []
        if not self.armed:
            return HelmCommand(tr.yaw_rad, 0.0, surface=True), out
        yaw, speed = tr.yaw_rad, 0.0
        if self.mode == "GUIDED" and self.target is not None:
            t = self.target
            self._surface = t.depth_m < AT_SURFACE_DEPTH_M
            if t.kind == "position":
                yaw, speed, _ = self._steer(t.east_m, t.north_m, self._min_radius_m)
            elif tr.t_s - t.set_at_s <= _VELOCITY_TARGET_TIMEOUT_S:
                yaw, speed = t.yaw_rad, t.speed_mps
        elif self.mode == "AUTO" and not self.mission_done:
            while self.current_seq < len(self.mission):
                wp = self._waypoint(self.current_seq)
                if wp is None:
                    self.current_seq += 1
                    continue
                self._surface = wp.depth_m < AT_SURFACE_DEPTH_M
                yaw, speed, arrived = self._steer(wp.east_m, wp.north_m, wp.acceptance_m)
                if not arrived:
                    break
                out.append(mavlink.MAVLink_mission_item_reached_message(wp.seq))
                self.current_seq += 1
                yaw, speed = tr.yaw_rad, 0.0
            if self.current_seq >= len(self.mission):
                self.mission_done = True
                self.current_seq = max(0, len(self.mission) - 1)
        return HelmCommand(yaw, speed, surface=self._surface), out

    def step(self, wall_s: float) -> list[Any]:
        """Advance the simulation by one step; the telemetry (and events) to send."""
        dt = self.sim_cfg.step_s
        cmd, out = self._command()
        before = self.sim.truth
        frame = self.sim.step(dt, cmd)
        tr = self.sim.truth
        cfg, ms, us = self.sim_cfg, self._boot_ms(), self._boot_us()
        d_yaw = wrap_angle(tr.yaw_rad - before.yaw_rad)  # counter-clockwise, truth
        heading = frame.compass_heading_rad
        if tr.t_s >= self._next_heartbeat - 1e-9:
            self._next_heartbeat += cfg.heartbeat_period_s
            out.append(self.heartbeat())
        # NED yaw is the compass heading, in (-pi, pi]; its rate is clockwise-positive.
        out.append(mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, wrap_angle(heading), 0.0, 0.0, -d_yaw / dt))
        # The DVL reading is in the body frame at the step's start; MAVLink wants it in the frame at the end,
        # FRD (y right): rotate by -d_yaw, then flip y.
        ax, ay = frame.dvl_body_mps[0] * dt, frame.dvl_body_mps[1] * dt
        c, s = math.cos(d_yaw), math.sin(d_yaw)
        bx, by = c * ax + s * ay, -s * ax + c * ay
        out.append(mavlink.MAVLink_vision_position_delta_message(
            us, int(dt * 1e6), [0.0, 0.0, -d_yaw], [bx, -by, tr.depth_m - before.depth_m], 100.0))
        lat, lon = self.frame.to_geodetic(tr.east_m, tr.north_m)
        ve = tr.speed_mps * math.cos(tr.yaw_rad) + tr.current_east_mps
        vn = tr.speed_mps * math.sin(tr.yaw_rad) + tr.current_north_mps
        depth_mm = round(frame.depth_m * 1e3)
        # NED velocity (cm/s) and altitude up (mm): vx north, vy east, relative_alt = -depth.
        out.append(mavlink.MAVLink_global_position_int_message(
            ms, round(lat * 1e7), round(lon * 1e7), -depth_mm, -depth_mm, _i16(vn * 100), _i16(ve * 100), 0,
            round(math.degrees(heading) * 100) % 36000))
        out.append(mavlink.MAVLink_local_position_ned_message(ms, tr.north_m, tr.east_m, tr.depth_m, vn, ve, 0.0))
        press = cfg.surface_pressure_hpa + cfg.water_density_kg_m3 * _GRAVITY_MPS2 * frame.depth_m / 100.0
        out.append(mavlink.MAVLink_scaled_pressure2_message(ms, press, 0.0, 1500, 0))
        if frame.gps is not None and self.vehicle.gps:  # a vehicle without GPS (gps = false) never has a fix
            glat, glon = self.frame.to_geodetic(frame.gps.east_m, frame.gps.north_m)
            out.append(self._gps(us, mavlink.GPS_FIX_TYPE_3D_FIX, glat, glon, math.hypot(ve, vn), 12))
        if tr.t_s >= self._next_slow - 1e-9:
            self._next_slow += 1.0
            if not tr.at_surface:
                out.append(self._gps(us, mavlink.GPS_FIX_TYPE_NO_FIX, 0.0, 0.0, 0.0, 0))
            out.append(mavlink.MAVLink_system_time_message(0, ms))
            if self.target is not None and self.target.kind == "position" and self.mode == "GUIDED":
                out.append(self._target_feedback())
            if self.mode == "AUTO" and self.mission:
                out.append(mavlink.MAVLink_mission_current_message(self.current_seq, len(self.mission), 0, 0))
        out.extend(self.poll(wall_s))
        return out

    def _gps(self, us: int, fix: int, lat: float, lon: float, speed_mps: float, sats: int) -> Any:
        h_acc = round(self.cfg.noise.gps_sigma_m * 1e3) if fix >= 3 else 0
        return mavlink.MAVLink_gps_raw_int_message(
            us, fix, round(lat * 1e7), round(lon * 1e7), 0, 100 if fix >= 3 else 9999, 65535,
            min(round(speed_mps * 100), 65534), 65535, sats, 0, h_acc, 0, 0, 0, 0)

    def heartbeat(self) -> Any:
        """A HEARTBEAT now (the mode, armed state and vehicle type)."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in ("GUIDED", "AUTO"):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(self.mav_type, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                 self._modes.get(self.mode, 0), status, 3)

    def _target_feedback(self) -> Any:
        t = self.target
        assert t is not None
        mask = _VEL_IGNORE | 0b1_1100_0000 | 0b1100_0000_0000
        if t.frame == "global":
            lat, lon = self.frame.to_geodetic(t.east_m, t.north_m)
            return mavlink.MAVLink_position_target_global_int_message(
                self._boot_ms(), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, round(lat * 1e7), round(lon * 1e7),
                -t.depth_m, 0, 0, 0, 0, 0, 0, 0, 0)
        return mavlink.MAVLink_position_target_local_ned_message(
            self._boot_ms(), mavlink.MAV_FRAME_LOCAL_NED, mask, t.north_m, t.east_m, t.depth_m, 0, 0, 0, 0, 0, 0, 0, 0)

    # -------------------------------------------------------------------------------- persistence

    def power_off_for(self, seconds: float) -> None:
        """The vehicle drifts, thrusters off and floating up, for ``seconds``; then the autopilot boots."""
        if seconds > 0:
            self.sim.step(seconds, HelmCommand(self.sim.truth.yaw_rad, 0.0, surface=True))
        self._t_boot0 = self._next_heartbeat = self._next_slow = self.sim.truth.t_s

    def state(self, wall_time_s: float) -> dict[str, Any]:
        """What a restart resumes from: the truth, the mission, and when it was saved (Unix s).

        Read back with :func:`mission_from_state` and ``TruthState(**state["truth"])``.
        """
        tr = self.sim.truth
        return {
            "truth": dataclasses.asdict(tr),
            "mission": [[m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3,
                         m.param4, m.x, m.y, m.z] for m in self.mission],
            "saved_unix_s": wall_time_s,
        }


def _i16(v: float) -> int:
    return int(min(max(round(v), -32768), 32767))


def mission_from_state(rows: Sequence[Sequence[Any]], system_id: int, component_id: int) -> list[Any]:
    return [mavlink.MAVLink_mission_item_int_message(
        system_id, component_id, int(r[0]), int(r[1]), int(r[2]), int(r[3]), int(r[4]), *(float(v) for v in r[5:9]),
        int(r[9]), int(r[10]), float(r[11]), mavlink.MAV_MISSION_TYPE_MISSION) for r in rows]
