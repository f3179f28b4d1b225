"""The agent's :class:`~vehicle_agent.drivers.port.VehicleDriver` for an ArduPilot autopilot (or ``fleet mavsim``).

:class:`MavlinkVehicleDriver` adapts :class:`~vehicle_agent.drivers.mavlink.link.MavlinkLink` to the agent's loop:
keyframes from the autopilot's telemetry in, the core's :class:`~vehicle_agent.guidance.GuidanceOutput`
out, as GUIDED position targets or as one-waypoint mission uploads (``mavlink.guidance``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any, Final

from fleet.clock import Clock
from fleet.config import Config, VehicleConfig
from fleet.errors import FleetError
from fleet.mavlink.codec import mavlink
from fleet.mavlink.links import ByteLink
from fleet.rejections import RejectionCounter
from vehicle_agent.beliefs import SensorFrame, wrap_angle
from vehicle_agent.drivers.mavlink.commands import MissionWaypoint
from vehicle_agent.drivers.mavlink.decode import GlobalPosition
from vehicle_agent.drivers.mavlink.link import LinkEvent, MavlinkLink
from vehicle_agent.drivers.port import DriverPoll
from vehicle_agent.guidance import GuidanceOutput

__all__ = ["DriverNotReady", "MavlinkVehicleDriver"]

_log = logging.getLogger(__name__)

_SURFACE_TYPES: Final = frozenset({mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_TYPE_GROUND_ROVER})
_CHAIN_EPS_S: Final = 1e-6


class DriverNotReady(FleetError):
    """The autopilot did not give a first keyframe (heartbeat, compass, DVL, depth) in time."""


def _finite_frame(f: SensorFrame) -> bool:
    values = [f.t_s, f.dt_s, *f.dvl_body_mps, f.compass_heading_rad, f.depth_m]
    if f.gps is not None:
        values += [f.gps.east_m, f.gps.north_m, f.gps.sigma_m]
    return all(math.isfinite(v) for v in values) and f.dt_s > 0


class MavlinkVehicleDriver:
    """One vehicle's autopilot as the agent's :class:`~vehicle_agent.drivers.port.VehicleDriver`.

    Use::

        drv = MavlinkVehicleDriver(name, cfg, clock)
        drv.start()
        heading_rad = drv.wait_ready(timeout_s=30.0)       # the first keyframe's compass heading
        core = VehicleCore(name, cfg, model, initial_heading_rad=heading_rad)
        while (out := core.command()) is not None:
            drv.command(out)
            for frame in drv.poll(timeout_s=1.0).frames:     # keyframes measured meanwhile, none lost
                core.on_frame(frame)
        drv.finish(); drv.close()

    :meth:`wait_ready` must come before the core is built: :class:`~vehicle_agent.agent_core.VehicleCore`
    needs the compass heading at the start of the first keyframe (``initial_heading_rad``). The keyframes
    measured while waiting are kept for the first :meth:`poll`, so the odometry chain is unbroken.

    **Guidance.** The core asks for a yaw and a speed. ``mavlink.guidance = "position_target"`` sends, on
    every :meth:`command`, a SET_POSITION_TARGET_* ``mavlink.carrot_m`` ahead of the autopilot's own
    position (GLOBAL_POSITION_INT) along the commanded yaw, at the vehicle's survey depth (or 0 m to
    surface), in GUIDED; the autopilot's controller then steers that yaw in its own navigation frame,
    whatever its offset from the agent's estimate. ``"mission"`` uploads that point as a one-waypoint
    mission (MISSION_ITEM_INT), switches to AUTO once the vehicle acks it, and uploads again when the yaw
    moves by more than ``mavlink.mission_yaw_tolerance_deg``, the vehicle has flown half way to it, or
    it should surface or dive. Acceptance is confirmed: position targets by POSITION_TARGET_* feedback,
    missions by MISSION_ACK (``stats()["guidance"]``). The mode and arming are requested until the
    heartbeat shows them (again after a reboot: ArduPilot comes back disarmed in its default mode), and
    DO_CHANGE_SPEED follows the commanded speed.

    **Recording.** The driver notes when the core's guidance switches the sonar's recording on and off, on
    the agent's clock (the end of the newest keyframe handed out when the command came, so to within the
    keyframes of one :meth:`poll`): ``stats()["recording_s"]``, a list of ``[start, end]`` intervals, from
    which ``fleet up`` computes the ground-truth coverage of a simulated MAVLink vehicle (``fleet mavsim``'s
    true track through the sensor curve while recording, as the simulator records it for ``driver = "sim"``).

    **Link health.** While the heartbeat watchdog says the link is lost, nothing is sent and
    :meth:`poll` reports ``link_up = False``; ``lost``, ``recovered`` and ``reboot`` events are passed on.
    No keyframes arrive then; when the link returns, the time without DVL data becomes one keyframe of
    its own (zero motion, its real length), so the chain stays consecutive. Frames the accumulator
    dropped (non-finite values, counted) are bridged the same way: each frame's ``t_s - dt_s`` is the
    previous frame's ``t_s``. Nothing non-finite is ever returned.

    **Start.** The chain starts where the core does, at time 0 of the agent's clock (the core's prior
    is the vehicle's start at t = 0): keyframes that end at or before 0 (an autopilot streaming before
    the fleet's mission time 0) are dropped, counted ``frames_before_start``, and the first keyframe is
    stretched back to 0 (counted ``frames_bridged``), so the motion the agent did not see (it connected
    late) is in the first keyframe's length. :meth:`wait_ready` returns the compass heading at the start
    of the first keyframe handed out.

    Concurrency: the underlying driver has one reader thread; everything here belongs to the agent's
    owner thread (house style 10).

    Args:
        name: the vehicle (a key of ``cfg.vehicles``); its ``mavlink`` table says how to reach it.
        cfg: the mission.
        clock: the agent's clock (mission time); for ``fleet mavsim`` it must run at mavsim's time scale.
        transport: a ready byte transport (tests); by default one is opened for ``mavlink.endpoint``.
        rejections: where bad input is counted (default: a counter for this vehicle's link).
    """

    def __init__(self, name: str, cfg: Config, clock: Clock, *, transport: ByteLink | None = None,
                 rejections: RejectionCounter | None = None) -> None:
        if name not in cfg.vehicles:
            raise FleetError(f"vehicle {name!r} is not in the config (vehicles: {', '.join(cfg.vehicles)})")
        self.name = name
        self.cfg = cfg
        self.vehicle: VehicleConfig = cfg.vehicles[name]
        self.mav_cfg = self.vehicle.mavlink.validated()
        self.clock = clock
        self.rejections = rejections if rejections is not None else RejectionCounter(f"vehicle {name} mavlink")
        # Fixes at the estimator's GPS rate; a little slack so a sender at exactly that rate is not decimated.
        self.driver = MavlinkLink(
            self.mav_cfg, clock=clock, keyframe_s=cfg.estimator.keyframe_s, gps_sigma_m=cfg.noise.gps_sigma_m,
            min_fix_interval_s=0.9 * cfg.planner.gps_fix_interval_s, transport=transport,
            rejections=self.rejections)
        self._frames: list[SensorFrame] = []  # measured, not yet handed out
        self._events: list[str] = []
        self._last_t: float | None = None  # end of the last frame in the chain (None: the chain starts at 0)
        self._start_heading: float | None = None  # compass heading at 0 when frames before it were dropped
        self._position: GlobalPosition | None = None
        self._depth_m = math.nan
        self._counts: Counter[str] = Counter()
        self._speed_sent: float | None = None
        self._mode_asked: tuple[str, float] | None = None  # (mode, agent time)
        self._arm_asked: float | None = None
        self._rebooted = False
        # Mission guidance: the waypoint last uploaded (east, north, depth, yaw) and whether it was acked.
        self._mission_wp: tuple[float, float, float, float] | None = None
        self._mission_acked = False
        self._uploading = False
        self._finished = False
        self._handed_t: float | None = None  # end of the newest keyframe handed out by poll()
        self._recording_since: float | None = None
        self._recording: list[tuple[float, float]] = []
        self._resumed_at: float | None = None  # end of the last keyframe the journal replayed

    # -------------------------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Open the link and start reading (returns at once; the vehicle may not be there yet)."""
        self.driver.start()

    def close(self) -> None:
        """Stop reading and release the link; idempotent."""
        self.driver.close()

    def __enter__(self) -> MavlinkVehicleDriver:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_port(self) -> int | None:
        """The bound port of a ``udpin`` endpoint (useful with port 0)."""
        return self.driver.local_port

    def wait_ready(self, timeout_s: float) -> float:
        """Wait (wall s) for the first keyframe; return its starting compass heading (rad, clockwise from
        north): :class:`~vehicle_agent.agent_core.VehicleCore`'s ``initial_heading_rad``.

        Raises:
            DriverNotReady: no keyframe within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            self._pump(0.05)
            heading = self._start_heading if self._start_heading is not None \
                else self.driver.accumulator.start_heading_rad
            if heading is not None and self._frames:
                return heading
            if time.monotonic() >= deadline:
                raise DriverNotReady(
                    f"vehicle {self.name}: no keyframe from {self.mav_cfg.endpoint} within {timeout_s:g} s "
                    f"(link {self.driver.link_state}; needs HEARTBEAT, ATTITUDE, {self.mav_cfg.dvl_source.upper()} "
                    f"and a depth)")

    # -------------------------------------------------------------------------------- reading

    def poll(self, timeout_s: float) -> DriverPoll:
        """Keyframes since the last call (waiting at most ``timeout_s`` wall s for one), link state, events."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._pump(min(0.05, max(0.0, deadline - time.monotonic())))
            if self._frames or self._events or time.monotonic() >= deadline:
                break
        frames, self._frames = self._frames, []
        events, self._events = self._events, []
        if frames:
            self._handed_t = frames[-1].t_s
        return DriverPoll(frames=frames, link_up=self.driver.link_up, events=events, depth_m=self._depth_m,
                          newest_t_s=self.clock.now_s())

    def _pump(self, timeout_s: float) -> None:
        u = self.driver.poll(timeout_s)
        for ev in u.events:
            self._on_event(ev)
        for r in u.readings:
            if isinstance(r, GlobalPosition):
                self._position = r
                self._depth_m = r.depth_m
        for kf in u.keyframes:
            self._add_frame(kf.frame, kf.dvl_gap_s)
        self._check_mission()

    def _on_event(self, ev: LinkEvent) -> None:
        text = ev.kind + (f": {ev.detail}" if ev.detail else "")
        self._events.append(text)
        self._counts[f"link_{ev.kind}"] += 1
        if ev.kind in ("reboot", "recovered"):
            # The autopilot may have lost its mode, arming, speed and mission: set them up again.
            self._rebooted = ev.kind == "reboot" or self._rebooted
            self._speed_sent = None
            self._mode_asked = None
            self._arm_asked = None
            self._mission_wp = None
            self._mission_acked = False

    def _add_frame(self, f: SensorFrame, gap_s: float) -> None:
        if not _finite_frame(f):  # the accumulator never lets one out; this is the last line of defence
            self.rejections.reject("frame_nonfinite", f"keyframe ending at {f.t_s!r}")
            return
        if self._last_t is None:
            if f.t_s <= _CHAIN_EPS_S:  # before the core's start
                self._counts["frames_before_start"] += 1
                self._start_heading = f.compass_heading_rad
                return
            self._last_t = 0.0
        t0 = f.t_s - f.dt_s
        if self._last_t is not None:
            if f.t_s <= self._last_t + _CHAIN_EPS_S:
                resumed = self._resumed_at is not None and f.t_s <= self._resumed_at + _CHAIN_EPS_S
                self._counts["frames_before_resume" if resumed else "frames_out_of_order"] += 1
                return
            if abs(t0 - self._last_t) > _CHAIN_EPS_S:
                # A dropped frame (or re-anchored clock) left a hole: stretch this frame over it with the
                # same displacement (no motion is known for the hole), so the chain stays consecutive.
                dt = f.t_s - self._last_t
                k = f.dt_s / dt
                gap_s += max(0.0, dt - f.dt_s)  # the hole's motion is unmeasured
                f = SensorFrame(t_s=f.t_s, dt_s=dt, dvl_body_mps=(f.dvl_body_mps[0] * k, f.dvl_body_mps[1] * k),
                                compass_heading_rad=f.compass_heading_rad, depth_m=f.depth_m, gps=f.gps)
                self._counts["frames_bridged"] += 1
        self._last_t = f.t_s
        long_gap = gap_s > self.mav_cfg.max_dvl_gap_s
        if gap_s > 0.0:
            # Over a long hole (a lost link, a restarted agent) the vehicle's path is unknown, so whatever its
            # sonar logged cannot be placed on the map: the interval is not credited, whatever the guidance.
            f = dataclasses.replace(f, dvl_gap_s=min(gap_s, f.dt_s), recording=False if long_gap else None)
        self._frames.append(f)
        self._counts["frames"] += 1
        if long_gap:
            self._counts["dvl_gap_frames"] += 1
            self._counts["dvl_gap_ms"] += round(gap_s * 1e3)

    # -------------------------------------------------------------------------------- guidance

    @property
    def link_up(self) -> bool:
        return self.driver.link_up

    def _is_surface_vehicle(self) -> bool:
        hb = self.driver.vehicle
        return hb is not None and hb.vehicle_type in _SURFACE_TYPES

    def _ensure(self, mode: str) -> bool:
        """Ask for ``mode`` and arming until the heartbeat shows them; True when they do."""
        hb = self.driver.vehicle
        if hb is None:
            return False
        now = self.clock.now_s()
        retry = self.mav_cfg.setup_retry_s
        ok = True
        if hb.mode != mode:
            ok = False
            if self._mode_asked is None or self._mode_asked[0] != mode or now - self._mode_asked[1] > retry:
                if self.driver.set_mode(mode):
                    self._counts[f"mode_requests_{mode.lower()}"] += 1
                    self._mode_asked = (mode, now)
        if not hb.armed:
            ok = False
            if self._arm_asked is None or now - self._arm_asked > retry:
                if self.driver.arm(True):
                    self._counts["arm_requests"] += 1
                    self._arm_asked = now
        return ok

    def _carrot(self, out: GuidanceOutput) -> tuple[float, float, float] | None:
        p = self._position
        if p is None:
            return None
        ahead = self.mav_cfg.carrot_m if out.speed_mps > 0 else 0.0
        depth = 0.0 if out.surface or self._is_surface_vehicle() else self.vehicle.depth_m
        # yaw is counter-clockwise from east in the local ENU frame.
        return (p.east_m + ahead * math.cos(out.yaw_rad), p.north_m + ahead * math.sin(out.yaw_rad), depth)

    def command(self, out: GuidanceOutput) -> None:
        """Ask the autopilot to fly ``out`` (nothing is sent while the link is down)."""
        if not (math.isfinite(out.yaw_rad) and math.isfinite(out.speed_mps)):
            self.rejections.reject("guidance_nonfinite", f"guidance {out!r}")
            return
        self._note_recording(bool(out.recording))
        if not self.driver.link_up:
            self._counts["guidance_suppressed"] += 1
            return
        target = self._carrot(out)
        if target is None:
            self._counts["guidance_no_position"] += 1
            return
        if out.speed_mps > 0 and (self._speed_sent is None or abs(out.speed_mps - self._speed_sent) > 1e-3):
            if self.driver.set_speed(out.speed_mps):
                self._speed_sent = out.speed_mps
        if self.mav_cfg.guidance == "mission":
            self._command_mission(out, target)
        else:
            self._ensure("GUIDED")
            if self.driver.send_position_target(*target):
                self._counts["targets_sent"] += 1

    def _command_mission(self, out: GuidanceOutput, target: tuple[float, float, float]) -> None:
        if self._mission_acked:
            self._ensure("AUTO")
        if self._uploading:
            return
        wp = self._mission_wp
        p = self._position
        assert p is not None
        if wp is not None:
            yaw_off = abs(wrap_angle(out.yaw_rad - wp[3]))
            left_m = math.hypot(wp[0] - p.east_m, wp[1] - p.north_m)
            if (math.degrees(yaw_off) <= self.mav_cfg.mission_yaw_tolerance_deg and wp[2] == target[2]
                    and left_m > 0.5 * self.mav_cfg.carrot_m):
                return
        radius = max(2.0, 0.25 * self.mav_cfg.carrot_m)
        if self.driver.start_mission_upload([MissionWaypoint(*target, acceptance_radius_m=radius)]):
            self._uploading = True
            self._mission_wp = (*target, out.yaw_rad)
            self._counts["missions_sent"] += 1

    def _check_mission(self) -> None:
        if not self._uploading:
            return
        state = self.driver.mission_state
        if state == "sending":
            return
        self._uploading = False
        if state == "accepted":
            self._mission_acked = True
            self._counts["missions_accepted"] += 1
        else:
            self._counts[f"missions_{state}"] += 1
            self._mission_wp = None  # try again at the next command

    def _command_time(self) -> float:
        """Where a command takes effect on the agent's clock: the end of the newest keyframe handed out
        (before the first: the start of the first keyframe, or now)."""
        if self._handed_t is not None:
            return self._handed_t
        if self._frames:
            return self._frames[0].t_s - self._frames[0].dt_s
        return self.clock.now_s()

    def _note_recording(self, recording: bool) -> None:
        if recording and self._recording_since is None:
            self._recording_since = self._command_time()
        elif not recording and self._recording_since is not None:
            t0, self._recording_since = self._recording_since, None
            t1 = self._command_time()
            if t1 > t0:
                self._recording.append((t0, t1))

    def recording_intervals(self) -> list[tuple[float, float]]:
        """``(start, end)`` on the agent's clock of every interval the guidance recorded (the open one up to
        the newest keyframe)."""
        out = list(self._recording)
        if self._recording_since is not None and self._handed_t is not None and self._handed_t > self._recording_since:
            out.append((self._recording_since, self._handed_t))
        return out

    def finish(self) -> None:
        """The survey is over: a submarine surfaces where it is, a boat holds there (GUIDED target)."""
        if self._finished:
            return
        self._finished = True
        self._note_recording(False)
        p = self._position
        if not self.driver.link_up or p is None:
            self._counts["finish_not_sent"] += 1
            return
        self._ensure("GUIDED")
        if self.driver.send_position_target(p.east_m, p.north_m, 0.0):
            self._counts["finish_sent"] += 1

    # -------------------------------------------------------------------------------- resuming

    def follow(self, frame: SensorFrame, out: GuidanceOutput | None) -> None:
        """The core replayed ``frame`` from its journal: the chain of keyframes continues at its end (the
        first keyframe measured now is stretched back to it, the time in between unmeasured motion:
        ``dvl_gap_s``), and the recording intervals follow the replayed guidance."""
        self._last_t = self._resumed_at = frame.t_s
        self._handed_t = frame.t_s
        self._frames = [f for f in self._frames if f.t_s - f.dt_s >= frame.t_s - _CHAIN_EPS_S]
        if out is not None:
            self._note_recording(bool(out.recording))
        self._counts["frames_replayed"] += 1

    def resume_state(self) -> dict[str, Any]:
        return {"last_t": self._last_t, "handed_t": self._handed_t, "recording_since": self._recording_since,
                "recording": [list(r) for r in self._recording]}

    def restore_state(self, state: Mapping[str, Any]) -> None:
        if not state:
            return
        self._last_t = self._resumed_at = state.get("last_t")
        self._handed_t = state.get("handed_t")
        self._recording_since = state.get("recording_since")
        self._recording = [(float(a), float(b)) for a, b in state.get("recording", [])]

    # -------------------------------------------------------------------------------- results

    def stats(self) -> dict[str, Any]:
        """The link's counters (see :meth:`MavlinkLink.stats`), ``agent``: frames handed out, bridged
        and gap frames, guidance sent, suppressed and confirmed, missions sent and accepted, mode and arming
        requests, link events; and ``recording_s`` (:meth:`recording_intervals`)."""
        out = self.driver.stats()
        agent = dict(sorted(self._counts.items()))
        agent["targets_confirmed"] = self.driver.targets.accepted_count
        out["agent"] = agent
        out["recording_s"] = [[t0, t1] for t0, t1 in self.recording_intervals()]
        return out
