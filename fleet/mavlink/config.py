"""How the agent reaches one vehicle's autopilot over MAVLink: the ``[vehicles.NAME.mavlink]`` settings.

A frozen, keyword-only dataclass with the :mod:`fleet.config` conventions (``problems()`` yields
``(key, value, expected)``), so it can move into ``fleet.config`` unchanged once the vehicle table has a
``driver`` key.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

from fleet.errors import ConfigError
from fleet.geodetic import DEFAULT_SIM_ORIGIN_DEG
from fleet.mavlink.endpoint import parse_endpoint

__all__ = ["DepthSource", "DvlSource", "GuidanceKind", "MavlinkDriverConfig", "TargetFrame"]

DepthSource = Literal["global_position", "scaled_pressure", "scaled_pressure2", "scaled_pressure3"]
DvlSource = Literal["vision_position_delta", "vision_speed_estimate"]
GuidanceKind = Literal["position_target", "mission"]
TargetFrame = Literal["global", "local_ned"]


@dataclass(frozen=True, kw_only=True)
class MavlinkDriverConfig:
    """How to reach one vehicle's autopilot and read it (a ``[vehicles.NAME.mavlink]`` table).

    Attributes:
        endpoint: ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``tcp:HOST:PORT``.
        system_id: the autopilot's MAVLink system id; messages from others are rejected.
        component_id: the autopilot's component id (1 = MAV_COMP_ID_AUTOPILOT1); its heartbeats feed the
            watchdog.
        own_system_id, own_component_id: ours (255 = a ground station, which ArduPilot's GCS failsafe
            listens to; 191 = MAV_COMP_ID_ONBOARD_COMPUTER).
        origin_lat_deg, origin_lon_deg: geodetic origin of the local frame (deg, WGS84).
        guidance: how the owner sends the plan: ``position_target`` (targets in GUIDED) or ``mission``
            (a MISSION_ITEM_INT upload, then AUTO); the driver offers both.
        target_frame: ``global`` (SET_POSITION_TARGET_GLOBAL_INT, origin-independent) or ``local_ned``
            (SET_POSITION_TARGET_LOCAL_NED; assumes the autopilot's EKF origin is ``origin_*``; see
            :func:`set_gps_global_origin`).
        depth_source: which message the depth is taken from.
        dvl_source: ``vision_position_delta`` (a DVL bridge's body-frame deltas) or
            ``vision_speed_estimate`` (world-frame velocity).
        heartbeat_timeout_s: the link is lost after this long without an autopilot heartbeat (wall s, at
            every time scale: an autopilot's heartbeat is 1 Hz of wall time).
        surface_depth_m: a GPS fix counts only shallower than this (m; above the simulator's 0.2 m to allow
            for depth noise).
        water_density_kg_m3, surface_pressure_hpa: for depth from pressure.
        max_speed_mps: a DVL, GPS or autopilot speed above this is rejected as absurd (m/s).
        max_range_m: a position farther than this from the origin is rejected (m).
        max_dvl_gap_s: a DVL gap longer than this (a lost link) becomes a keyframe of its own (s).
        max_heading_age_s: a keyframe waits for a compass reading at most this far from its end (s).
        clock_tolerance_s: timestamps that disagree with the clock offset by more than this are a
            clock change (wall s: the driver multiplies it by the agent clock's time scale).
        target_tolerance_m: POSITION_TARGET_* feedback this close to the sent target confirms it (m).
        target_timeout_s: an unconfirmed target times out after this (agent s).
        queue_size: readings buffered between the reader thread and :meth:`MavlinkLink.poll`.
        carrot_m: how far ahead of the autopilot's position, along the commanded yaw, a GUIDED position
            target (or a mission's waypoint) is put (m); beyond the autopilot's waypoint radius.
        mission_yaw_tolerance_deg: with ``guidance = "mission"``, a new one-waypoint mission is uploaded
            when the commanded yaw differs from the uploaded one by more than this (deg).
        setup_retry_s: how long to wait for a mode change or arming to show in a heartbeat before asking
            again (agent s).
        mavsim: ``fleet up`` serves this vehicle from a ``fleet mavsim`` it starts on the endpoint (which
            must be on this machine), as a rehearsal without the autopilot; the agent is the same.
    """

    endpoint: str = "udpin:0.0.0.0:14550"
    system_id: int = 1
    component_id: int = 1
    own_system_id: int = 255
    own_component_id: int = 191
    origin_lat_deg: float = DEFAULT_SIM_ORIGIN_DEG[0]
    origin_lon_deg: float = DEFAULT_SIM_ORIGIN_DEG[1]
    guidance: GuidanceKind = "position_target"
    target_frame: TargetFrame = "global"
    depth_source: DepthSource = "global_position"
    dvl_source: DvlSource = "vision_position_delta"
    heartbeat_timeout_s: float = 3.0
    surface_depth_m: float = 0.5
    water_density_kg_m3: float = 1025.0
    surface_pressure_hpa: float = 1013.25
    max_speed_mps: float = 10.0
    max_range_m: float = 100_000.0
    max_dvl_gap_s: float = 2.0
    max_heading_age_s: float = 2.0
    clock_tolerance_s: float = 2.0
    target_tolerance_m: float = 1.0
    target_timeout_s: float = 10.0
    queue_size: int = 4096
    carrot_m: float = 20.0
    mission_yaw_tolerance_deg: float = 5.0
    setup_retry_s: float = 2.0
    mavsim: bool = False

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        """``(key, value, expected)`` for every invalid value (the convention of :mod:`fleet.config`)."""
        try:
            kind = parse_endpoint(self.endpoint).kind
        except ConfigError:
            kind = "tcpin"
        if kind == "tcpin":
            yield "endpoint", self.endpoint, "udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
        for name in ("system_id", "own_system_id"):
            if not 1 <= getattr(self, name) <= 255:
                yield name, getattr(self, name), "an integer in [1, 255]"
        for name in ("component_id", "own_component_id"):
            if not 0 <= getattr(self, name) <= 255:
                yield name, getattr(self, name), "an integer in [0, 255]"
        if not -89.0 <= self.origin_lat_deg <= 89.0:
            yield "origin_lat_deg", self.origin_lat_deg, "a latitude in [-89, 89]"
        if not -180.0 <= self.origin_lon_deg <= 180.0:
            yield "origin_lon_deg", self.origin_lon_deg, "a longitude in [-180, 180]"
        for name in ("heartbeat_timeout_s", "surface_depth_m", "water_density_kg_m3", "surface_pressure_hpa",
                     "max_speed_mps", "max_range_m", "max_dvl_gap_s", "max_heading_age_s", "clock_tolerance_s",
                     "target_tolerance_m", "target_timeout_s", "carrot_m", "mission_yaw_tolerance_deg",
                     "setup_retry_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                yield name, v, "a number > 0"
        if not 16 <= self.queue_size <= 1_000_000:
            yield "queue_size", self.queue_size, "an integer in [16, 1000000]"

    def validated(self) -> MavlinkDriverConfig:
        """This config, or a :class:`ConfigError` naming the first bad key."""
        for name, value, expected in self.problems():
            raise ConfigError(f"mavlink.{name} must be {expected}, got {value!r}")
        return self
