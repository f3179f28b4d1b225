"""The MAVLink vehicle driver: an autopilot's telemetry in, the planner's guidance out.

The pure parts live in their own modules; this one holds the link watchdog and the I/O adapter:

* :mod:`fleet.mavlink.config`: :class:`MavlinkDriverConfig` (endpoint, ids, origin, limits).
* :mod:`vehicle_agent.drivers.mavlink.decode`: pymavlink messages -> typed readings, bad input rejected and
  counted; frame, depth and time conventions are stated there.
* :mod:`vehicle_agent.drivers.mavlink.clock_sync`: the autopilot's boot time -> the agent's clock; reboots re-anchor it.
* :mod:`vehicle_agent.drivers.mavlink.keyframes`: readings -> per-keyframe ``SensorFrame`` values for
  :class:`~vehicle_agent.odometry.OdometryBuilder`.
* :mod:`vehicle_agent.drivers.mavlink.commands`: position targets, modes, arming, mission upload.
* here: :class:`LinkMonitor` (heartbeat watchdog) and :class:`MavlinkLink` (transport, reader thread,
  bounded queue, lifecycle).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from fleet.clock import Clock
from fleet.errors import RejectedInput
from fleet.mavlink.codec import MavlinkCodec, mavlink
from fleet.mavlink.config import MavlinkDriverConfig
from fleet.mavlink.links import ByteLink, open_link
from fleet.rejections import RejectionCounter, strict_mode
from vehicle_agent.drivers.mavlink.commands import (
    MissionState,
    MissionUpload,
    MissionWaypoint,
    TargetConfirmation,
    TargetStatus,
    arm_command,
    change_speed_command,
    mission_items,
    position_target_global,
    position_target_local_ned,
    set_mode_command,
)
from vehicle_agent.drivers.mavlink.decode import (
    Heartbeat,
    MavlinkDecoder,
    MissionEvent,
    PositionTargetFeedback,
    Reading,
    Reboot,
)
from vehicle_agent.drivers.mavlink.keyframes import Keyframe, KeyframeAccumulator

__all__ = ["DriverUpdate", "LinkEvent", "LinkEventKind", "LinkMonitor", "LinkState", "MavlinkLink"]

_log = logging.getLogger(__name__)

LinkState = Literal["waiting", "connected", "lost", "recovered"]
LinkEventKind = Literal["connected", "lost", "recovered", "reboot"]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """A change of the link's health at agent time ``t_s``."""

    t_s: float
    kind: LinkEventKind
    detail: str = ""


class LinkMonitor:
    """Heartbeat watchdog::

        waiting --heartbeat--> connected --no heartbeat for timeout_s--> lost --heartbeat--> recovered
                                                                          ^                      |
                                                                          +------- timeout ------+

    Its times are whatever clock the caller gives it; :class:`MavlinkLink` gives it wall seconds (an
    autopilot's heartbeat is 1 Hz of wall time, whatever the mission's time scale).

    Not thread-safe: the driver calls it under its lock.
    """

    def __init__(self, heartbeat_timeout_s: float) -> None:
        self.timeout_s = heartbeat_timeout_s
        self.state: LinkState = "waiting"
        self.last_heartbeat_s: float | None = None
        self._lost_at_s: float | None = None
        self.heartbeats = 0
        self.losses = 0
        self.reboots = 0

    @property
    def is_up(self) -> bool:
        """Connected or recovered."""
        return self.state in ("connected", "recovered")

    def heartbeat(self, t_s: float, *, event_t_s: float | None = None) -> LinkEvent | None:
        """An autopilot heartbeat arrived at ``t_s`` (the watchdog's clock); events are stamped
        ``event_t_s`` (default ``t_s``)."""
        self.heartbeats += 1
        self.last_heartbeat_s = t_s if self.last_heartbeat_s is None else max(self.last_heartbeat_s, t_s)
        stamp = t_s if event_t_s is None else event_t_s
        if self.state == "waiting":
            self.state = "connected"
            return LinkEvent(stamp, "connected")
        if self.state == "lost":
            self.state = "recovered"
            down = f", down {t_s - self._lost_at_s:.1f} s" if self._lost_at_s is not None else ""
            return LinkEvent(stamp, "recovered", f"loss {self.losses}{down}")
        return None

    def check(self, t_s: float, *, event_t_s: float | None = None) -> LinkEvent | None:
        """The watchdog at ``t_s``: a ``lost`` event (stamped ``event_t_s``, default ``t_s``) when the last
        heartbeat is older than the timeout."""
        if self.is_up and self.last_heartbeat_s is not None and t_s - self.last_heartbeat_s > self.timeout_s:
            self.state = "lost"
            self.losses += 1
            self._lost_at_s = t_s
            return LinkEvent(t_s if event_t_s is None else event_t_s, "lost",
                             f"no heartbeat for {t_s - self.last_heartbeat_s:.1f} s")
        return None

    def reboot(self, t_s: float, detail: str = "") -> LinkEvent:
        """The autopilot rebooted (its clock restarted)."""
        self.reboots += 1
        return LinkEvent(t_s, "reboot", detail)


@dataclass(frozen=True, slots=True)
class DriverUpdate:
    """What :meth:`MavlinkLink.poll` returns: completed keyframes, link events, and every reading."""

    keyframes: list[Keyframe] = field(default_factory=list)
    events: list[LinkEvent] = field(default_factory=list)
    readings: list[Reading] = field(default_factory=list)


class MavlinkLink:
    """One autopilot over MAVLink: telemetry to keyframes for the estimator, guidance to the autopilot.

    Concurrency: one reader thread (``mavlink-<endpoint>``) receives bytes, parses them, decodes them,
    runs the heartbeat watchdog and pushes readings and link events onto a bounded deque (the oldest
    reading is dropped, and counted, when it is full; link events are never dropped); every second it
    also sends our own HEARTBEAT, so a ``udpout`` peer learns where we are and ArduPilot's GCS failsafe
    is fed. The watchdog counts wall seconds (``wall_clock``), not mission seconds: an autopilot sends its
    heartbeat at 1 Hz of wall time, so ``heartbeat_timeout_s`` means the same at every time scale, and a
    busy machine at 20x real time does not see a link loss in every 0.15 s stall; events are stamped
    with the agent's (mission) time. For the same reason the clock mapping's jitter tolerance
    (``clock_tolerance_s``, wall s) is multiplied by the clock's time scale (``clock.scale`` when it has
    one): a reader thread that waits 0.2 wall s for the GIL at 20x receives samples 4 agent s late, which
    is jitter, not a reboot. Everything else (:meth:`poll`, the keyframe accumulator, guidance, the mission upload)
    belongs to the one thread that owns the driver. ``_lock`` guards the deque, the event list, the
    decoder's counters and the link monitor; ``_send_lock`` guards the codec's sequence number and the
    transport's send side.

    Guidance is only sent while the link is up (the ``send`` methods return False otherwise). After a
    reboot the autopilot comes up disarmed in its default mode: the owner must set the mode and arm again.

    In strict mode (tests) a rejection raises in the reader thread; the driver re-raises it from the next
    :meth:`poll`.

    Args:
        config: the link, ids, origin and limits.
        clock: the agent's clock (mission time); receive times come from it.
        keyframe_s: the estimator's keyframe interval (s).
        gps_sigma_m: the estimator's GPS standard deviation (m).
        min_fix_interval_s: minimum time between fixes passed on (s).
        transport: a ready transport (tests); by default one is opened for ``config.endpoint``.
        rejections: where bad input is counted.
        wall_clock: monotonic wall seconds for the heartbeat watchdog (tests give their own).
    """

    def __init__(
        self,
        config: MavlinkDriverConfig,
        *,
        clock: Clock,
        keyframe_s: float,
        gps_sigma_m: float,
        min_fix_interval_s: float = 0.0,
        transport: ByteLink | None = None,
        rejections: RejectionCounter | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config.validated()
        self.clock = clock
        self.wall_clock = wall_clock
        self.rejections = rejections if rejections is not None else RejectionCounter("mavlink driver")
        scale = getattr(clock, "scale", 1.0)
        scale = float(scale) if isinstance(scale, int | float) and math.isfinite(scale) and scale > 1.0 else 1.0
        self.decoder = MavlinkDecoder(
            dataclasses.replace(self.config, clock_tolerance_s=self.config.clock_tolerance_s * scale),
            rejections=self.rejections)
        self.accumulator = KeyframeAccumulator(
            keyframe_s=keyframe_s, gps_sigma_m=gps_sigma_m, dvl_source=self.config.dvl_source,
            depth_source=self.config.depth_source, surface_depth_m=self.config.surface_depth_m,
            min_fix_interval_s=min_fix_interval_s, max_dvl_gap_s=self.config.max_dvl_gap_s,
            max_heading_age_s=self.config.max_heading_age_s,
            rejections=RejectionCounter("mavlink keyframes", strict=None),
        )
        self.targets = TargetConfirmation(tolerance_m=self.config.target_tolerance_m,
                                          timeout_s=self.config.target_timeout_s)
        self.frame = self.decoder.frame
        self._codec = MavlinkCodec(self.config.own_system_id, self.config.own_component_id)
        self._transport = transport
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._queue: deque[Reading] = deque(maxlen=self.config.queue_size)
        self._events: list[LinkEvent] = []
        self._monitor = LinkMonitor(self.config.heartbeat_timeout_s)
        self._stats: Counter[str] = Counter()  # guarded by _lock
        self._reader_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending = DriverUpdate()
        self._vehicle: Heartbeat | None = None
        self._mission: MissionUpload | None = None

    # -------------------------------------------------------------------------------- lifecycle

    def start(self) -> MavlinkLink:
        """Open the transport and start the reader thread."""
        if self._thread is not None:
            return self
        if self._transport is None:
            self._transport = open_link(self.config.endpoint, key="mavlink.endpoint")
        self._stop.clear()
        self._thread = threading.Thread(target=self._read_loop, name=f"mavlink-{self.config.endpoint}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader thread and close the transport; idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._transport is not None:
            self._transport.close()

    def __enter__(self) -> MavlinkLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_port(self) -> int | None:
        """The bound local port of a ``udpin`` endpoint (useful with port 0), else None."""
        port = getattr(self._transport, "local_port", None)
        return int(port) if port is not None else None

    # -------------------------------------------------------------------------------- reader thread

    def _read_loop(self) -> None:
        assert self._transport is not None
        transport = self._transport
        next_heartbeat = 0.0
        while not self._stop.is_set():
            try:
                chunks = transport.recv(0.05)
                t = self.clock.now_s()
                wall = self.wall_clock()
                msgs = [m for c in chunks for m in self._codec.parse(c)]
                with self._lock:
                    for m in msgs:
                        self._stats["messages"] += 1
                        for r in self.decoder.decode(m, t):
                            self._push(r, wall)
                    ev = self._monitor.check(wall, event_t_s=t)
                    if ev is not None:
                        self._events.append(ev)
                        _log.warning("MAVLink link to system %s lost: %s", self.config.system_id, ev.detail)
                now = time.monotonic()
                if now >= next_heartbeat:
                    next_heartbeat = now + 1.0
                    self._send([mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                        mavlink.MAV_STATE_ACTIVE, 3)])
            except RejectedInput as exc:  # strict mode: hand it to the owner
                with self._lock:
                    if self._reader_error is None:
                        self._reader_error = exc
            except Exception as exc:  # a bug must not silently stop the vehicle's telemetry
                with self._lock:
                    self._stats["reader_errors"] += 1
                    first = self._stats[f"reader_error:{type(exc).__name__}"] == 0
                    self._stats[f"reader_error:{type(exc).__name__}"] += 1
                    if strict_mode() and self._reader_error is None:
                        self._reader_error = exc
                if first:
                    _log.exception("MAVLink reader error; further ones of this kind are only counted")
                self._stop.wait(0.05)  # no busy loop on a persistent failure

    def _push(self, r: Reading, wall_s: float) -> None:
        """Under ``_lock``; ``wall_s``: when it was received (the watchdog's clock)."""
        if isinstance(r, Heartbeat) and r.component_id == self.config.component_id:
            ev = self._monitor.heartbeat(wall_s, event_t_s=r.t_s)
            if ev is not None:
                self._events.append(ev)
                _log.info("MAVLink link to system %s %s", self.config.system_id, ev.kind)
        elif isinstance(r, Reboot) and r.component_id == self.config.component_id:
            self._events.append(self._monitor.reboot(r.t_s, f"boot time {r.remote_s:.1f} s"))
        if len(self._queue) == self._queue.maxlen:
            self._stats["queue_dropped"] += 1
        self._queue.append(r)

    # -------------------------------------------------------------------------------- owner thread

    def poll(self, timeout_s: float = 0.0) -> DriverUpdate:
        """Everything that arrived since the last call: keyframes, link events, readings.

        Waits up to ``timeout_s`` (wall s) for at least one reading. Also answers the mission protocol and
        checks position-target feedback.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            self._drain()
            if self._pending.readings or self._pending.events or time.monotonic() >= deadline:
                break
            time.sleep(min(0.01, max(0.0, deadline - time.monotonic())))
        out, self._pending = self._pending, DriverUpdate()
        return out

    def _drain(self) -> None:
        with self._lock:
            err, self._reader_error = self._reader_error, None
            readings = list(self._queue)
            self._queue.clear()
            events, self._events = self._events, []
        if err is not None:
            raise err
        p = self._pending
        p.events.extend(events)
        p.readings.extend(readings)
        now_wall = time.monotonic()
        for r in readings:
            p.keyframes.extend(self.accumulator.add(r))
            if isinstance(r, Heartbeat) and r.component_id == self.config.component_id:
                self._vehicle = r
            elif isinstance(r, PositionTargetFeedback):
                self.targets.feedback(r)
            elif isinstance(r, MissionEvent) and self._mission is not None:
                self._send(self._mission.on_event(r, now_wall))
        if self._mission is not None:
            self._send(self._mission.poll(now_wall))

    def _send(self, msgs: Sequence[Any]) -> None:
        if not msgs or self._transport is None:
            return
        with self._send_lock:
            data = b"".join(self._codec.encode(m) for m in msgs)
            self._transport.send(data)

    @property
    def link_state(self) -> LinkState:
        with self._lock:
            return self._monitor.state

    @property
    def link_up(self) -> bool:
        with self._lock:
            return self._monitor.is_up

    def clock_offset_s(self) -> float | None:
        """Agent time - the autopilot's boot time (s), as the clock sync has it now; None before the first."""
        with self._lock:
            return self.decoder.clock_offset_s(self.config.component_id)

    @property
    def vehicle(self) -> Heartbeat | None:
        """The autopilot's latest heartbeat seen by :meth:`poll` (mode, armed, type), or None."""
        return self._vehicle

    def _guidance(self, msgs: Sequence[Any], what: str) -> bool:
        if not self.link_up:
            self._stats_add("guidance_suppressed")
            _log.debug("not sending %s: link %s", what, self.link_state)
            return False
        self._send(msgs)
        self._stats_add(f"sent_{what}")
        return True

    def _stats_add(self, key: str) -> None:
        with self._lock:
            self._stats[key] += 1

    def set_mode(self, mode: str) -> bool:
        """Ask for an ArduPilot mode by name (``GUIDED``, ``AUTO``); False when unknown or the link is down.

        Confirmation is the next heartbeat's :attr:`Heartbeat.mode`.
        """
        if self._vehicle is None:
            return False
        msg = set_mode_command(self._vehicle.vehicle_type, mode, target_system=self.config.system_id,
                               target_component=self.config.component_id)
        return msg is not None and self._guidance([msg], "mode")

    def arm(self, armed: bool = True) -> bool:
        """Arm (or disarm) the autopilot; confirmation is :attr:`Heartbeat.armed`."""
        return self._guidance([arm_command(armed, target_system=self.config.system_id,
                                           target_component=self.config.component_id)], "arm")

    def set_speed(self, speed_mps: float) -> bool:
        """The speed the autopilot flies to targets and waypoints at (m/s)."""
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            raise ValueError(f"speed_mps must be > 0, got {speed_mps!r}")
        return self._guidance([change_speed_command(speed_mps, target_system=self.config.system_id,
                                                    target_component=self.config.component_id)], "speed")

    def send_position_target(self, east_m: float, north_m: float, depth_m: float) -> bool:
        """A GUIDED position target at a local point and depth; False when the link is down.

        Watch :attr:`target_status` for the autopilot's confirmation.
        """
        if not _finite(east_m, north_m, depth_m):
            raise ValueError(f"position target must be finite, got {east_m!r}, {north_m!r}, {depth_m!r}")
        cfg = self.config
        if cfg.target_frame == "global":
            msg = position_target_global(self.frame, target_system=cfg.system_id, target_component=cfg.component_id,
                                         east_m=east_m, north_m=north_m, depth_m=depth_m)
        else:
            msg = position_target_local_ned(target_system=cfg.system_id, target_component=cfg.component_id,
                                            east_m=east_m, north_m=north_m, depth_m=depth_m)
        if not self._guidance([msg], "position_target"):
            return False
        self.targets.sent(self.clock.now_s(), east_m, north_m, depth_m)
        return True

    @property
    def target_status(self) -> TargetStatus:
        """Whether the last position target was confirmed by POSITION_TARGET_* feedback."""
        return self.targets.status(self.clock.now_s())

    def start_mission_upload(self, waypoints: Sequence[MissionWaypoint]) -> bool:
        """Begin uploading a mission; :meth:`poll` carries the protocol on. False when the link is down."""
        cfg = self.config
        items = mission_items(self.frame, waypoints, target_system=cfg.system_id, target_component=cfg.component_id)
        upload = MissionUpload(items, target_system=cfg.system_id, target_component=cfg.component_id)
        msgs = upload.start(time.monotonic())
        if not self._guidance(msgs, "mission_count"):
            return False
        self._mission = upload
        return True

    @property
    def mission_state(self) -> MissionState:
        return "idle" if self._mission is None else self._mission.state

    def upload_mission(self, waypoints: Sequence[MissionWaypoint], *, timeout_s: float = 15.0) -> MissionState:
        """Upload a mission and wait for the vehicle's MISSION_ACK (wall s); readings received meanwhile
        are kept for the next :meth:`poll`."""
        if not self.start_mission_upload(waypoints):
            return "failed"
        deadline = time.monotonic() + timeout_s
        while self.mission_state == "sending" and time.monotonic() < deadline:
            self._drain()
            time.sleep(0.01)
        return self.mission_state

    def stats(self) -> dict[str, Any]:
        """Counters: ``link`` (state, heartbeats, losses, reboots), ``rejected`` by reason, ``ignored``,
        ``keyframes`` (accumulator counters), ``driver`` (messages, drops, guidance sent and suppressed),
        ``lost_messages`` (sequence gaps)."""
        with self._lock:
            return {
                "link": {"state": self._monitor.state, "heartbeats": self._monitor.heartbeats,
                         "losses": self._monitor.losses, "reboots": self._monitor.reboots},
                "rejected": dict(sorted((self.rejections.counts + self.accumulator.rejections.counts).items())),
                "ignored": dict(sorted(self.decoder.ignored.items())),
                "keyframes": dict(sorted(self.accumulator.stats.items())),
                "driver": dict(sorted(self._stats.items())),
                "lost_messages": self.decoder.lost_messages,
            }
