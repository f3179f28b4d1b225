"""The simulated vehicle as a :class:`~vehicle_agent.drivers.port.VehicleDriver`: the fleet simulator over Zenoh.

The simulator (:mod:`simulation.sim_process`) steps the vehicle in mission time and publishes one
:class:`~fleet.wire.messages.SimFrame` per keyframe on ``sim/frames/<name>``; this driver hands them to
the agent in order and publishes the agent's :class:`~fleet.wire.messages.Setpoint` on
``vehicle/<name>/setpoint``. The simulator holds the last setpoint until a newer one arrives, as an
autopilot does. While no frame comes (before the simulator steps the first keyframe, or while the link
is down) the latest setpoint is sent again every ``resend_s``: a setpoint published before the route to
the simulator existed would otherwise be lost, and the vehicle would wait at the surface (taking GPS
fixes that the in-process runner never sees) until the agent's next one. The simulator keeps the newest
by sequence number, so a copy changes nothing.

Keyframes are counted input (house style 12): they must all reach the estimator, in order, once. A frame
that arrives twice is dropped (counted ``duplicate``); a gap (the agent joined late, the router was away,
a queue overflowed) is filled from the simulator's history queryable (``sim/history/<name>/<first>``)
before any later frame is handed on. Frames past the gap wait in a reorder buffer meanwhile. A frame the
simulator cannot have stepped yet (an index beyond the latest its history reply names) is rejected, so
one bogus index cannot make the driver ask for the gap before it at every poll; and a gap the history
could not fill is asked for again at most every ``history_retry_s``.

While the router is unreachable no frame arrives: the simulated vehicle lives in the simulator process on
the other side of the router, so the agent cannot dead-reckon (there is nothing to dead-reckon from) and
``poll`` reports ``link_up = False``; the simulated vehicle keeps following its last setpoint. When the
router returns, the history fills the gap and the survey goes on from where the vehicle really is.

Concurrency: the subscriber callback only pushes raw bytes onto a bounded queue; everything else runs on
the agent's owner thread (``poll`` also issues the history queries, waiting at most ``history_timeout_s``).
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any

from fleet.config import Config
from fleet.errors import FleetError
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.port import Handle, Transport, TransportError
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import FrameBatch, GpsFix, Setpoint, SimFrame
from vehicle_agent.beliefs import PositionFix, SensorFrame
from vehicle_agent.drivers.port import DriverPoll
from vehicle_agent.guidance import GuidanceOutput

__all__ = ["SimDriver", "frame_from_message", "frame_to_message"]

_log = logging.getLogger(__name__)


def frame_to_message(vehicle: str, index: int, frame: SensorFrame) -> SimFrame:
    """The wire form of one simulated keyframe."""
    gps = None
    if frame.gps is not None:
        gps = GpsFix(t_s=frame.gps.t_s, east_m=frame.gps.east_m, north_m=frame.gps.north_m, sigma_m=frame.gps.sigma_m)
    return SimFrame(
        vehicle=vehicle,
        index=index,
        t_s=frame.t_s,
        dt_s=frame.dt_s,
        dvl_forward_mps=frame.dvl_body_mps[0],
        dvl_left_mps=frame.dvl_body_mps[1],
        compass_heading_rad=frame.compass_heading_rad,
        depth_m=frame.depth_m,
        gps=gps,
        recording=frame.recording,
    )


def frame_from_message(msg: SimFrame) -> SensorFrame:
    """The simulator's :class:`~vehicle_agent.beliefs.SensorFrame` from its wire form."""
    gps = None
    if msg.gps is not None:
        gps = PositionFix(t_s=msg.gps.t_s, east_m=msg.gps.east_m, north_m=msg.gps.north_m, sigma_m=msg.gps.sigma_m)
    return SensorFrame(
        t_s=msg.t_s,
        dt_s=msg.dt_s,
        dvl_body_mps=(msg.dvl_forward_mps, msg.dvl_left_mps),
        compass_heading_rad=msg.compass_heading_rad,
        depth_m=msg.depth_m,
        gps=gps,
        recording=msg.recording,
    )


class SimDriver:
    """One sim-driven vehicle, seen from its agent; implements :class:`~vehicle_agent.drivers.port.VehicleDriver`.

    Concurrency: the Zenoh callback only enqueues (``_inbox``, bounded; an overflow is counted and later
    filled from the history); every other method runs on the agent's owner thread.

    Args:
        name: The vehicle.
        cfg: The mission (keyframe interval, start heading).
        transport: The agent's transport (not closed here).
        keys: The fleet's key expressions.
        rejections: Where undecodable messages are counted (default: a new counter).
        link_timeout_s: Wall seconds without a frame after which the link is reported down.
        history_timeout_s: Longest wait for one history reply, wall s.
        queue_size: Capacity of the inbound queue.
        resend_s: Wall seconds without a frame after which the latest setpoint is sent again.
        history_retry_s: Wall seconds before a gap the history did not fill is asked for again.
    """

    def __init__(
        self,
        name: str,
        cfg: Config,
        transport: Transport,
        keys: FleetKeys,
        *,
        rejections: RejectionCounter | None = None,
        link_timeout_s: float = 2.0,
        history_timeout_s: float = 1.0,
        queue_size: int = 65536,
        resend_s: float = 0.25,
        history_retry_s: float = 0.5,
    ) -> None:
        self.name = name
        self._cfg = cfg
        self._transport = transport
        self._keys = keys
        self.rejections = rejections if rejections is not None else RejectionCounter(f"sim driver {name}")
        self._decoder = MessageDecoder(f"sim driver {name}", rejections=self.rejections)
        self._link_timeout_s = link_timeout_s
        self._history_timeout_s = history_timeout_s
        self._inbox: queue.Queue[bytes] = queue.Queue(maxsize=queue_size)
        self._handle: Handle | None = None
        # owner thread only
        self._next_index = 1
        self._newest_index = 0  # the newest keyframe the simulator is known to have produced
        self._pending: dict[int, SimFrame] = {}
        self._last_frame_wall: float | None = None
        self._link_up = False
        self._seq = 0
        self._resend_s = resend_s
        self._last_guidance: bytes | None = None
        self._last_sent_wall = -math.inf
        self._last_out: GuidanceOutput | None = None
        self._history_retry_s = history_retry_s
        self._next_fill = -math.inf  # monotonic s: when a gap may be asked for again
        self._stats: Counter[str] = Counter()
        self._overflow = 0  # written by the callback thread; a plain int increment is atomic enough to count

    def wait_ready(self, timeout_s: float) -> float:
        """The simulated compass heading at mission time 0 (keyframe 0 of the simulator's history), rad.

        Raises:
            FleetError: The simulator did not answer within ``timeout_s`` (wall s).
        """
        t0 = time.monotonic()
        try:
            replies = self._transport.get(self._keys.sim_history(self.name, 0), timeout_s=timeout_s)
        except TransportError as exc:
            time.sleep(max(0.0, timeout_s - (time.monotonic() - t0)))
            raise FleetError(f"the simulator is not reachable: {exc}") from exc
        for _key, payload in replies:
            batch = self._decoder.decode(payload, FrameBatch)
            if batch is not None and batch.vehicle == self.name and batch.frames and batch.frames[0].index == 0:
                heading = batch.frames[0].compass_heading_rad
                if math.isfinite(heading):
                    return heading
        time.sleep(max(0.0, timeout_s - (time.monotonic() - t0)))  # no busy loop while nobody answers
        raise FleetError("the simulator has not answered with the vehicle's start yet")

    # --------------------------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self._handle is None:
            self._handle = self._transport.subscribe(self._keys.sim_frames(self.name), self._on_frame)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def _on_frame(self, key: str, payload: bytes) -> None:
        try:
            self._inbox.put_nowait(payload)
        except queue.Full:
            self._overflow += 1

    # --------------------------------------------------------------------------------- keyframes

    def poll(self, timeout_s: float) -> DriverPoll:
        events: list[str] = []
        raw: list[bytes] = []
        try:
            raw.append(self._inbox.get(timeout=max(0.0, timeout_s)))
        except queue.Empty:
            pass
        while True:
            try:
                raw.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        for payload in raw:
            self._accept(self._decoder.decode(payload, SimFrame))
        frames: list[SensorFrame] = []
        self._release(frames)
        if self._pending and self._next_index not in self._pending and time.monotonic() >= self._next_fill:
            self._fill_gap(frames)
        now = time.monotonic()
        if frames or raw:
            self._last_frame_wall = now
        up = self._last_frame_wall is not None and now - self._last_frame_wall < self._link_timeout_s
        if not up and self._last_guidance is not None and now - self._last_sent_wall >= self._resend_s:
            self._send(self._last_guidance, resend=True)
        if up != self._link_up:
            self._link_up = up
            events.append("recovered" if up else "lost")
            self._stats["link_recovered" if up else "link_lost"] += 1
        depth = frames[-1].depth_m if frames else math.nan
        newest = max(self._newest_index, self._next_index - 1) * self._cfg.estimator.keyframe_s
        return DriverPoll(frames=frames, link_up=up, events=events, depth_m=depth, newest_t_s=newest)

    def _accept(self, msg: SimFrame | None) -> None:
        if msg is None:
            return
        if msg.vehicle != self.name:
            self.rejections.reject("frame_vehicle_mismatch", f"frame of {msg.vehicle!r} on {self.name!r}'s key")
            return
        if msg.index < self._next_index or msg.index in self._pending:
            self._stats["duplicate"] += 1
            return
        self._newest_index = max(self._newest_index, msg.index)
        if abs(msg.dt_s - self._cfg.estimator.keyframe_s) > 1e-6 or msg.index > 10_000_000:
            self.rejections.reject("frame_interval", f"frame {msg.index} with dt_s {msg.dt_s}")
            return
        self._pending[msg.index] = msg

    def _release(self, frames: list[SensorFrame]) -> None:
        while self._next_index in self._pending:
            msg = self._pending.pop(self._next_index)
            frames.append(frame_from_message(msg))
            self._next_index += 1
            self._stats["frames"] += 1

    def _fill_gap(self, frames: list[SensorFrame]) -> None:
        """Ask the simulator's history for the frames from ``_next_index`` until the gap is closed."""
        for _ in range(64):  # bounded: each reply carries a batch
            if not self._pending or self._next_index in self._pending:
                break
            try:
                replies = self._transport.get(
                    self._keys.sim_history(self.name, self._next_index), timeout_s=self._history_timeout_s
                )
            except TransportError as exc:
                _log.warning("history query for %s failed: %s", self.name, exc)
                break
            self._stats["history_queries"] += 1
            got = 0
            for _key, payload in replies:
                batch = self._decoder.decode(payload, FrameBatch)
                if batch is None or batch.vehicle != self.name:
                    continue
                self._newest_index = max(self._newest_index, batch.latest_index)
                if batch.frames and batch.frames[0].index > self._next_index:
                    self._history_rolled_past(batch.frames[0].index)
                for msg in batch.frames:
                    before = len(self._pending)
                    self._accept(msg)
                    got += len(self._pending) - before
                self._drop_beyond(batch.latest_index)
            self._stats["history_frames"] += got
            n0 = len(frames)
            self._release(frames)
            if len(frames) == n0:  # the history no longer holds the missing frames, or no answer
                self._stats["history_misses"] += 1
                self._next_fill = time.monotonic() + self._history_retry_s
                break

    def _history_rolled_past(self, oldest: int) -> None:
        """The history no longer holds the keyframe the agent needs: it joined more than the history's
        length (the mission's duration) after the simulator started. Said once; the vehicle stays held."""
        self._stats["history_lost"] += 1
        if self._stats["history_lost"] == 1:
            _log.error("%s needs keyframe %d but the simulator's history starts at %d: the agent joined more "
                       "than the mission's duration late; restart the simulator with it", self.name,
                       self._next_index, oldest)

    def _drop_beyond(self, latest_index: int) -> None:
        """Reject waiting frames the simulator has not stepped yet (its history's latest is ``latest_index``)."""
        for index in [i for i in self._pending if i > latest_index]:
            del self._pending[index]
            self.rejections.reject("frame_beyond_simulator", f"frame {index}, the simulator is at {latest_index}")

    # --------------------------------------------------------------------------------- guidance

    def command(self, out: GuidanceOutput) -> None:
        self._last_out = out
        self._publish(out, finished=False)

    def finish(self) -> None:
        self._publish(self._last_out, finished=True)

    def _publish(self, out: GuidanceOutput | None, *, finished: bool) -> None:
        self._seq += 1
        # A finished survey ends with the keyframe that the last setpoint was for (the core has consumed it;
        # frames the driver handed on beyond it are not the survey's).
        t_s = (out.t_s + self._cfg.estimator.keyframe_s if finished else out.t_s) if out is not None else 0.0
        msg = Setpoint(
            vehicle=self.name,
            t_s=t_s,
            seq=self._seq,
            yaw_rad=out.yaw_rad if out is not None else 0.0,
            speed_mps=out.speed_mps if out is not None and not finished else 0.0,
            surface=out.surface if out is not None and not finished else True,
            recording=bool(out.recording) if out is not None and not finished else False,
            finished=finished,
        )
        data = encode(msg)
        self._last_guidance = data
        self._send(data, resend=False)

    def _send(self, data: bytes, *, resend: bool) -> None:
        self._last_sent_wall = time.monotonic()
        try:
            self._transport.publish(self._keys.setpoint(self.name), data, reliable=True)
            self._stats["guidance_resent" if resend else "guidance_sent"] += 1
        except TransportError as exc:
            self._stats["guidance_failed"] += 1
            _log.warning("guidance for %s not sent: %s", self.name, exc)

    # --------------------------------------------------------------------------------- resuming

    def follow(self, frame: SensorFrame, out: GuidanceOutput | None) -> None:
        """The core replayed ``frame`` from its journal: the next frame to hand on is the one after it."""
        self._next_index = round(frame.t_s / self._cfg.estimator.keyframe_s) + 1
        for k in [k for k in self._pending if k < self._next_index]:
            del self._pending[k]
        if out is not None:
            self._last_out = out
        self._stats["frames_replayed"] += 1

    def resume_state(self) -> dict[str, Any]:
        return {"next_index": self._next_index}

    def restore_state(self, state: Mapping[str, Any]) -> None:
        if "next_index" in state:
            self._next_index = int(state["next_index"])

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(sorted(self._stats.items()))
        out["queue_overflow"] = self._overflow
        out["next_index"] = self._next_index
        out["rejected"] = self.rejections.as_dict()
        return out
