"""``fleet agent``: one vehicle's agent, a Zenoh peer that runs the vehicle's core against its driver.

:class:`VehicleAgent` runs the loop of :mod:`vehicle_agent.agent_core` against a
:class:`~vehicle_agent.drivers.port.VehicleDriver` (``sim``: :class:`~vehicle_agent.drivers.sim.SimDriver`;
``mavlink``: ``vehicle_agent.drivers.mavlink.driver.MavlinkVehicleDriver``), every input of the core
going through its journal first (:class:`~vehicle_agent.runtime.journaled_core.JournaledCore`)::

    out = core.command()  ->  driver.command(out)
    for each keyframe the driver measured: core.on_frame(frame); out = core.command();
                                           a TDMA slot due? packet = core.make_packet(slot)
                                           newest frame of the poll? driver.command(out); transmit packet
                                           every arrival up to the frame's time -> core.on_arrival(rx)
    then a checkpoint when due, and at most one telemetry message

**Resuming.** With a journal (``OUT/journal/agent-<name>/``, ``--journal``), a restarted agent replays it
into its core before anything else (the driver follows: the sim driver asks the simulator's history for
the keyframes after the last one replayed, each saying whether the sonar recorded over it; the MAVLink
driver stretches its first keyframe back over the gap, as unmeasured motion not credited to the map),
publishes its resumed telemetry at once, and carries on. Only the newest keyframe of a poll sends its
guidance (older ones are history being caught up on), and a slot met too late for its packet to fit the
slot on the channel is not sent (``tx_late``): no stale setpoints, no catch-up burst. A transmission with no router to take it is refused here too (``tx_no_router``). The counters the
traffic accounting needs are journaled with the inputs, so they survive the restart.

The guidance for the next keyframe goes out before anything that can take long: an arrival's global
update (window re-solve and coverage recompute) or telemetry encoding. The simulator steps the next
keyframe one keyframe interval (``1 / runtime.time_scale`` wall s) after it published this one, so that
is the agent's whole budget. The estimator sees exactly the in-process runner's sequence (an arrival is
handed over at the first keyframe at or after its arrival time, after that keyframe and its slot); only
the guidance sees an arrival's update one keyframe later than in process.

Acoustic transmissions go out as :class:`~fleet.wire.messages.AcousticTx` on the vehicle's
``acoustic/tx`` key with ``send_time_s`` = the slot's start; the emulator answers with a
:class:`~fleet.wire.messages.TxReport` and delivers teammates' packets as
:class:`~fleet.wire.messages.AcousticRx` on ``acoustic/rx``. Telemetry for shoreside (``MapImage``,
``PoseGraph``, ``Plan``, ``Status``) is published best effort (newest wins) at most at the
``runtime.*_rate_hz`` rates, and each latest copy is served on ``vehicle/<name>/state/<topic>`` so that
a dashboard that starts late catches up. The agent announces itself on ``alive/agent/<name>``.

The agent is a peer that keeps retrying its router: if the router is unreachable it keeps running its
vehicle (with MAVLink the vehicle link does not depend on Zenoh: it keeps dead-reckoning and surveying;
with the sim driver the simulated vehicle is on the other side of the router, so it waits for keyframes,
see :mod:`vehicle_agent.drivers.sim`), and it joins as soon as the router appears.

At the end it writes ``agent_<name>.json`` (the core's summary, acomms, driver and runtime counters, the
estimated track, GPS fixes and planned legs) and ``agent_<name>_coverage.npz`` (``prob_covered`` and
``mean_confidence`` grids) into ``--out``.

Telemetry is coalesced: each topic keeps its rate, and one pass of the loop publishes at most one of
them (the most overdue), so the topics never pile up between two keyframes.

The agent times its own work per keyframe (``runtime.timing_ms`` in its results: frame, command, slot,
arrivals, telemetry per topic; count, mean, max, and for the response from a frame's hand-over to its
guidance p50/p95/p99).

Concurrency: the owner thread (the caller of :meth:`VehicleAgent.run`) owns the core, the driver and all
counters. Zenoh callbacks only push raw bytes onto the bounded ``_rx_inbox`` (an overflow is counted).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import importlib.util
import json
import logging
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from fleet import process_kit
from fleet.clock import Clock
from fleet.config import Config
from fleet.errors import ConfigError, FleetError
from fleet.journal import (
    Journal,
    JournalContents,
    JournalIdentity,
    code_fingerprint,
    mission_id,
    open_journal,
)
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.port import Handle, LatestState, Transport, TransportError
from fleet.wire.codec import MessageDecoder, MessageEncodeError, encode
from fleet.wire.messages import AcousticRx, AcousticTx, MapImage, Plan, PoseGraph, Status, TxReport
from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.drivers.port import VehicleDriver
from vehicle_agent.guidance import GuidanceOutput
from vehicle_agent.runtime import telemetry

if TYPE_CHECKING:  # loaded when the agent runs, so that ``fleet agent --help`` needs no GTSAM
    from vehicle_agent.agent_core import VehicleCore
    from vehicle_agent.runtime.journaled_core import FrameStep, JournaledCore, ResumeInfo

__all__ = ["AgentSettings", "VehicleAgent", "main", "make_driver"]

_log = logging.getLogger(__name__)

PROGRESS_EVERY_S: Final = 60.0
"""Mission seconds between the agent's progress lines (``progress NAME: mission T s, covered F``)."""


@dataclass(frozen=True, kw_only=True)
class AgentSettings:
    """How a :class:`VehicleAgent` runs, besides what it runs.

    Attributes:
        router_connected: Reports whether the session reaches the router (the status, and whether a
            transmission can reach the channel at all); None: always.
        strict: Rejections raise (None: from ``FLEET_STRICT``).
        rx_queue_size: Capacity of the inbound acoustic queue.
        journal: The vehicle's journal, locked by the caller (None: no journal).
        resume: What the journal held, to resume from (None: a new survey).
        epoch_wall_s: The mission epoch, written into the journal (None: not known).
        clock: The fleet's mission clock when the agent knows it (``--epoch``): a slot whose packet could no
            longer reach the channel in time is then known to be past even when the vehicle's data lag.
    """

    router_connected: Callable[[], bool] | None = None
    strict: bool | None = None
    rx_queue_size: int = 4096
    journal: Journal | None = None
    resume: JournalContents | None = None
    epoch_wall_s: float | None = None
    clock: Clock | None = None


_JOURNALED_COUNTS: Final = frozenset({
    "frames", "tx_published", "tx_accepted", "tx_refused", "tx_no_router", "tx_late",
    "rx_delivered", "rx_partial", "rx_range_only",
})
"""The agent's counters that survive a restart (the traffic accounting needs them): journaled as they change."""


class VehicleAgent:
    """One vehicle's agent: core, driver, acoustic link and telemetry; a context manager.

    Concurrency: see the module docstring (one owner thread; callbacks only enqueue).

    Args:
        name: The vehicle.
        cfg: The mission.
        transport: The agent's session (not closed here).
        driver: The vehicle (started and closed by the agent).
        keys: The fleet's key expressions.
        settings: How it runs (:class:`AgentSettings`).
        strict: Shorthand for ``settings.strict``.
    """

    def __init__(
        self,
        name: str,
        cfg: Config,
        transport: Transport,
        driver: VehicleDriver,
        keys: FleetKeys,
        *,
        settings: AgentSettings | None = None,
        strict: bool | None = None,
    ) -> None:
        s = settings or AgentSettings()
        self.name = name
        self.cfg = cfg
        self.settings = s
        self._transport = transport
        self.driver = driver
        self._keys = keys
        self._jcore: JournaledCore | None = None
        self._router_connected = s.router_connected
        self.rejections = RejectionCounter(f"agent {name}", strict=s.strict if strict is None else strict)
        self._decoder = MessageDecoder(f"agent {name}", rejections=self.rejections)
        self._rx_inbox: queue.Queue[bytes] = queue.Queue(maxsize=s.rx_queue_size)
        self._rx_overflow = 0  # written by the callback thread only
        self._handles: list[Handle] = []
        self._state: dict[str, LatestState] = {}
        self.counts: Counter[str] = Counter()
        self._tx_seq = 0
        self._last_pub: dict[str, float] = {}
        self._next_progress_s = 0.0
        self._connected: bool | None = None
        self._frames_at_loss = 0
        self.done = False
        self._out: GuidanceOutput | None = None
        self._sent_out: GuidanceOutput | None = None  # the last guidance handed to the driver
        self._arrivals: list[AcousticRx] = []  # decoded, waiting for the keyframe at their arrival time
        self.resumed: ResumeInfo | None = None
        self.timing = process_kit.Durations()

    @property
    def core(self) -> VehicleCore:
        if self._jcore is None or not self._jcore.started:
            raise FleetError(f"agent {self.name}: the vehicle never became ready, so there is no core yet")
        return self._jcore.core

    @property
    def has_core(self) -> bool:
        return self._jcore is not None and self._jcore.started

    def _journaled_core(self) -> JournaledCore:
        if self._jcore is None:
            from vehicle_agent.reading_model import SingleReadingModel
            from vehicle_agent.runtime.journaled_core import JournaledCore

            self._jcore = JournaledCore(self.name, self.cfg, SingleReadingModel.from_config(self.cfg),
                                        journal=self.settings.journal)
        return self._jcore

    def _build_core(self, stop: threading.Event) -> bool:
        """Start the core: from the journal when there is one to resume, else from the driver's initial
        heading (waiting for it); False if ``stop`` came first."""
        if self.has_core:
            return True
        jcore = self._journaled_core()
        resume = self.settings.resume
        if resume is not None and not resume.empty:
            self._resume(jcore, resume)
            jcore.open(first_seq=resume.total, epoch_wall_s=self.settings.epoch_wall_s)
            return True
        heading: float | None = None
        while heading is None:
            if stop.is_set():
                return False
            try:
                heading = float(self.driver.wait_ready(1.0))
            except FleetError as exc:  # not ready yet: keep waiting, say so once in a while
                self.counts["wait_ready_timeouts"] += 1
                if self.counts["wait_ready_timeouts"] % 30 == 1:
                    process_kit.say(f"agent {self.name}: waiting for the vehicle: {exc}")
        jcore.open(first_seq=0, epoch_wall_s=self.settings.epoch_wall_s)
        t0 = time.perf_counter()
        self._out = jcore.start(heading)
        self._say_ready(time.perf_counter() - t0)
        return True

    def _say_ready(self, start_s: float) -> None:
        """One line when the core has started; a warning when its kernels were compiled only now."""
        clock = self.settings.clock
        when = f" at mission time {clock.now_s():.1f} s" if clock is not None else ""
        k = _kernel_counts()
        process_kit.say(f"agent {self.name}: core ready{when} in {start_s:.1f} s "
                        f"({k['from_cache']} kernel signatures from the cache, {k['compiled']} compiled)")
        if k["compiled"]:
            process_kit.say(f"warning: agent {self.name}: {k['compiled']} kernel signatures were compiled after the "
                            "mission started, the vehicle unguided meanwhile: run `fleet compile CONFIG` on this "
                            "machine before a mission")

    def _resume(self, jcore: JournaledCore, contents: JournalContents) -> None:
        """Replay the journal into the core (the driver follows); nothing is sent meanwhile."""
        from vehicle_agent.runtime.journaled_core import CheckpointUnusable

        def on_step(step: FrameStep) -> None:
            self.counts["frames"] += 1
            self._out = step.out
            self.done = step.out is None
            self.driver.follow(step.frame, step.out)

        def on_count(name: str, n: int) -> None:
            self.counts[name] += n

        def on_checkpoint(extra: Mapping[str, Any]) -> None:
            self.counts.update(extra.get("counts", {}))
            self.driver.restore_state(extra.get("driver", {}))
            self._out, self.done = extra.get("out"), bool(extra.get("done", False))

        try:
            info = jcore.resume(contents, on_step=on_step, on_count=on_count, on_checkpoint=on_checkpoint)
        except CheckpointUnusable as exc:
            process_kit.say(f"agent {self.name}: {exc}; replaying the journal from its start")
            assert self.settings.journal is not None
            self.counts.clear()
            contents = self.settings.journal.read(use_checkpoint=False)
            info = jcore.resume(contents, on_step=on_step, on_count=on_count, on_checkpoint=on_checkpoint)
        self.resumed = info
        m = self.core.coverage.metrics()
        since = f" after the checkpoint at record {info.checkpoint_seq}" if info.checkpoint_seq else ""
        process_kit.say(
            f"agent {self.name}: resumed from its journal: {info.records} records{since} replayed in "
            f"{info.wall_s:.2f} s; mission {info.t_s:.0f} s, covered {m.fraction_covered:.4f}"
            + (", survey already finished" if self.done else ""))

    def _checkpoint_state(self) -> dict[str, Any]:
        return {"counts": {k: v for k, v in self.counts.items() if k in _JOURNALED_COUNTS},
                "driver": self.driver.resume_state(), "out": self._out, "done": self.done}

    def _count(self, name: str, *, commit: bool = False) -> None:
        """Count one event that the traffic accounting needs (journaled, so it survives a restart)."""
        self.counts[name] += 1
        if self._jcore is not None and self._jcore.started:
            self._jcore.count(name, commit=commit)

    # --------------------------------------------------------------------------------- lifecycle

    def start(self) -> VehicleAgent:
        t = self._transport
        self._handles.append(t.subscribe(self._keys.acoustic_rx(self.name), self._on_rx))
        for topic in ("map", "graph", "plan", "status"):
            self._state[topic] = LatestState(t, self._keys.state(self.name, topic))
        self._handles.append(t.declare_liveliness(self._keys.alive("agent", self.name)))
        self.driver.start()
        return self

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            if self._jcore is not None:
                self._jcore.close()
            for h in self._handles:
                h.close()
            self._handles.clear()
            for s in self._state.values():
                s.close()
            self._state.clear()

    def __enter__(self) -> VehicleAgent:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_rx(self, key: str, payload: bytes) -> None:
        try:
            self._rx_inbox.put_nowait(payload)
        except queue.Full:
            self._rx_overflow += 1

    # --------------------------------------------------------------------------------- the loop

    def run(self, stop: threading.Event, *, poll_s: float = 0.05) -> bool:
        """Survey until the core is done or ``stop`` is set; True when the survey finished."""
        if not self._build_core(stop):
            return False
        if self._out is None:
            self.done = True
        else:
            self.driver.command(self._out)
            self._sent_out = self._out
        if self.resumed is not None:
            self._telemetry(final=True)  # the resumed state at once, before anything new comes in
        while not self.done and not stop.is_set():
            poll = self.driver.poll(poll_s)
            for ev in poll.events:
                _log.info("%s: vehicle link %s", self.name, ev)
            self._drain_rx()
            live_t_s = poll.newest_t_s
            if self.settings.clock is not None:
                live_t_s = max(self.settings.clock.now_s(), live_t_s if math.isfinite(live_t_s) else -math.inf)
            for i, frame in enumerate(poll.frames):
                self._frame_step(frame, newest=i == len(poll.frames) - 1, live_t_s=live_t_s)
                if self.done:
                    break
            self._check_router()
            self._checkpoint()
            self._telemetry(final=False)
            self._progress()
        self._drain_rx()
        if self.done:
            self.driver.finish()
        self._await_reports(stop)
        self._telemetry(final=True)
        return self.done

    def _frame_step(self, frame: SensorFrame, *, newest: bool, live_t_s: float) -> None:
        """One keyframe: the core's step (journaled first), its guidance, its slot's packet, arrivals due.

        Only the newest frame of a poll sends its guidance: older ones are history being caught up on, and
        their setpoints would be stale before they arrived.
        """
        clock = time.perf_counter
        jcore = self._journaled_core()
        t0 = clock()
        step = jcore.frame(frame)
        self.counts["frames"] += 1
        t1 = clock()
        prev, self._out = self._out, step.out
        if step.out is None:
            self.done = True
            if prev is not None and prev is not self._sent_out:  # the survey ends at this frame: say so
                self.driver.command(prev)
        elif newest:
            self.driver.command(step.out)
            self._sent_out = step.out
        if newest or step.out is None:
            self.timing.add("response", clock() - t0)
        t2 = clock()
        if step.packet is not None and step.slot is not None:
            self._transmit(step.slot, step.packet, live_t_s)
        t3 = clock()
        self._drain_rx()
        used = self._use_arrivals(frame.t_s)
        t4 = clock()
        self.timing.add("frame", t1 - t0)
        self.timing.add("command", t2 - t1)
        self.timing.add("slot", t3 - t2)
        if used:
            self.timing.add("arrivals", t4 - t3)

    def _checkpoint(self) -> None:
        jcore = self._jcore
        if jcore is None or not jcore.checkpoint_due():
            return
        t0 = time.perf_counter()
        size = jcore.checkpoint(self._checkpoint_state())
        self.timing.add("checkpoint", time.perf_counter() - t0)
        _log.info("%s: checkpoint at mission %.0f s, %d bytes", self.name, self.core.t_s, size)

    def _await_reports(self, stop: threading.Event, timeout_s: float = 2.0) -> None:
        """Wait (bounded) for the emulator's report on every transmission published, so the counts close."""
        deadline = time.monotonic() + timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            c = self.counts
            if c["tx_published"] <= c["tx_accepted"] + c["tx_refused"]:
                return
            if self._connected is False:  # no router: no report is coming
                return
            time.sleep(0.01)
            self._drain_rx()

    def _use_arrivals(self, t_s: float) -> int:
        """Hand the core every arrival up to mission time ``t_s``, in arrival order; how many.

        As in the in-process runner, an arrival is used at the first keyframe at or after its arrival time.
        """
        if not self._arrivals:
            return 0
        due = [rx for rx in self._arrivals if rx.arrival_time_s <= t_s + 1e-6]
        if not due:
            return 0
        self._arrivals = [rx for rx in self._arrivals if rx.arrival_time_s > t_s + 1e-6]
        jcore = self._journaled_core()
        for rx in sorted(due, key=lambda r: r.arrival_time_s):
            jcore.arrival(rx)
        return len(due)

    def _check_router(self) -> None:
        if self._router_connected is None:
            return
        up = self._router_up()
        if up != self._connected:
            if self._connected is not None or up:  # no message for "not connected" at the start
                alone = ""
                if up and self.counts["router_losses"]:  # what it did on its own meanwhile
                    alone = f" (surveyed {self.counts['frames'] - self._frames_at_loss} keyframes while it was away)"
                process_kit.say(f"agent {self.name}: router {'connected' if up else 'lost'}{alone}")
                self.counts["router_connects" if up else "router_losses"] += 1
            if not up:
                self._frames_at_loss = self.counts["frames"]
            self._connected = up

    # --------------------------------------------------------------------------------- acoustics

    def _transmit(self, slot: int, payload: bytes, live_t_s: float) -> None:
        """Publish the slot's packet, unless the slot is past (met while catching up on history, too late for
        the packet to fit its slot: counted ``tx_late``) or no router can take it (``tx_no_router``): both are
        transmissions refused here."""
        ch = self.cfg.channel
        send_time_s = slot * ch.tdma_slot_s
        if math.isfinite(live_t_s) and live_t_s - send_time_s > ch.tdma_slot_s - ch.guard_s:
            self._count("tx_late")
            return
        if self._router_connected is not None and not self._router_up():
            self._count("tx_no_router")
            return
        self._tx_seq += 1
        msg = AcousticTx(payload=payload, send_time_s=send_time_s, seq=self._tx_seq)
        self._count("tx_published", commit=True)  # on the disk before it is on the water
        try:
            self._transport.publish(self._keys.acoustic_tx(self.name), encode(msg), reliable=True)
        except TransportError as exc:  # the session is closing: the packet is lost on the water
            self.counts["tx_failed"] += 1
            _log.info("%s: transmission not published: %s", self.name, exc)

    def _router_up(self) -> bool:
        assert self._router_connected is not None
        try:
            return bool(self._router_connected())
        except Exception:  # a closed session: not connected
            return False

    def _drain_rx(self) -> None:
        while True:
            try:
                payload = self._rx_inbox.get_nowait()
            except queue.Empty:
                return
            msg = self._decoder.decode(payload)
            if msg is None:
                continue
            if isinstance(msg, TxReport):
                if msg.sender != self.name:
                    self.rejections.reject("report_not_ours", f"TxReport of {msg.sender!r}")
                    continue
                self._count("tx_accepted" if msg.accepted else "tx_refused")
            elif isinstance(msg, AcousticRx):
                if msg.receiver != self.name or msg.sender == self.name or msg.sender not in self.cfg.vehicles:
                    self.rejections.reject("arrival_not_ours", f"arrival {msg.sender!r} -> {msg.receiver!r}")
                    continue
                self._count(f"rx_{msg.fate}")
                self._arrivals.append(msg)
            else:
                self.rejections.reject("unexpected_message", f"{type(msg).__name__} on the rx key")

    # --------------------------------------------------------------------------------- telemetry

    def _publish(self, topic: str, msg: Any, *, reliable: bool = False) -> None:
        try:
            data = encode(msg)
        except MessageEncodeError as exc:  # a NaN in an estimate: skip this copy, count it
            self.counts[f"telemetry_unencodable_{topic}"] += 1
            _log.warning("%s: %s telemetry not encodable: %s", self.name, topic, exc)
            return
        key = self._keys.telemetry(self.name, topic)  # type: ignore[arg-type]
        try:
            self._transport.publish(key, data, reliable=reliable)
            self.counts[f"telemetry_{topic}"] += 1
        except TransportError as exc:
            self.counts["telemetry_failed"] += 1
            _log.debug("%s: telemetry not published: %s", self.name, exc)
        state = self._state.get(topic)
        if state is not None:
            state.update(self._keys.state(self.name, topic), data)  # type: ignore[arg-type]

    def _telemetry(self, *, final: bool) -> None:
        """Publish the most overdue telemetry topic (every topic when ``final``)."""
        rt = self.cfg.runtime
        rates = {"status": rt.status_rate_hz, "map": rt.map_rate_hz, "graph": rt.graph_rate_hz,
                 "plan": rt.graph_rate_hz}
        now = time.monotonic()
        if final:
            topics = list(rates)
        else:
            overdue = {t: now - self._last_pub.get(t, -math.inf) - 1.0 / r for t, r in rates.items()}
            best = max(overdue, key=lambda t: overdue[t])
            topics = [best] if overdue[best] >= 0.0 else []
        make = {"status": self.status_message, "map": self.map_message, "graph": self.graph_message,
                "plan": self.plan_message}
        for topic in topics:
            self._last_pub[topic] = now
            t0 = time.perf_counter()
            self._publish(topic, make[topic](), reliable=final and topic == "status")
            self.timing.add(f"telemetry_{topic}", time.perf_counter() - t0)

    def _progress(self) -> None:
        """A progress line in the log every :data:`PROGRESS_EVERY_S` of mission time (``fleet up`` shows it)."""
        t = self.core.t_s
        if t < self._next_progress_s:
            return
        self._next_progress_s = t + PROGRESS_EVERY_S
        m = self.core.estimator.coverage.metrics()
        process_kit.say(f"progress {self.name}: mission {t:.0f} s, covered {m.fraction_covered:.4f}")

    def status_message(self) -> Status:
        return telemetry.status(
            self.core,
            done=self.done,
            acomms_sent=self.counts["tx_published"],
            acomms_received=self.counts["rx_delivered"] + self.counts["rx_partial"] + self.counts["rx_range_only"],
            router_connected=bool(self._connected) if self._router_connected is not None else True,
        )

    def map_message(self) -> MapImage:
        return telemetry.map_image(self.core)

    def graph_message(self) -> PoseGraph:
        return telemetry.pose_graph(self.core)

    def plan_message(self) -> Plan:
        return telemetry.plan(self.core)

    # --------------------------------------------------------------------------------- results

    def result(self) -> dict[str, Any]:
        core = self.core
        b = core.belief()
        counts = dict(sorted(self.counts.items()))
        counts["rx_queue_overflow"] = self._rx_overflow
        counts["arrivals_unused"] = len(self._arrivals)
        return {
            "vehicle": self.name,
            "driver": self.cfg.vehicles[self.name].driver,
            "finished": self.done,
            "summary": core.summary(),
            "acomms": core.acomms_summary(),
            "runtime": {"counts": counts, "rejected": self.rejections.as_dict(), "timing_ms": self.timing.summary(),
                        "cpu_s": time.process_time(), "kernels": _kernel_counts()},
            "driver_stats": self.driver.stats(),
            "final_belief": {"t_s": b.t_s, "east_m": b.east_m, "north_m": b.north_m},
            "est_path_m": core.est_path_m,
            "est_track": [list(p) for p in core.est_track],
            "fixes": [list(p) for p in core.fixes],
            "planned": [[list(p) for p in leg] for leg in core.planned_polylines()],
            "journal": self._journal_summary(),
        }

    def _journal_summary(self) -> dict[str, Any]:
        jcore, r = self._jcore, self.resumed
        return {
            "enabled": self.settings.journal is not None,
            "bytes_this_run": jcore.journal_bytes if jcore is not None else 0,
            "checkpoints_this_run": jcore.checkpoints if jcore is not None else 0,
            "checkpoint_bytes": jcore.checkpoint_bytes if jcore is not None else 0,
            "resumed": None if r is None else {"records": r.records, "checkpoint_seq": r.checkpoint_seq,
                                               "frames": r.frames, "t_s": r.t_s, "wall_s": r.wall_s},
        }

    def write(self, out: Path) -> dict[str, Any]:
        out.mkdir(parents=True, exist_ok=True)
        res = self.result()
        cmap = self.core.coverage
        np.savez(
            out / f"agent_{self.name}_coverage.npz",
            prob_covered=np.asarray(cmap.prob_covered_grid, dtype=np.float32),
            mean_confidence=np.asarray(cmap.mean_confidence_grid, dtype=np.float32),
        )
        (out / f"agent_{self.name}.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
        return res


def _kernel_counts() -> dict[str, int]:
    """The kernel signatures this process loaded from numba's cache and compiled (0 once ``fleet compile`` ran)."""
    from vehicle_agent.kernels import cache_report

    k = cache_report()
    return {"signatures": k.signatures, "from_cache": k.from_cache, "compiled": k.compiled}


def make_driver(name: str, cfg: Config, transport: Transport, keys: FleetKeys, clock_factory: Any) -> VehicleDriver:
    """The vehicle's driver from ``vehicles.<name>.driver``.

    Raises:
        FleetError: ``mavlink`` without the MAVLink agent driver installed.
    """
    kind = cfg.vehicles[name].driver
    if kind == "sim":
        from vehicle_agent.drivers.sim import SimDriver

        return SimDriver(name, cfg, transport, keys)
    if importlib.util.find_spec("vehicle_agent.drivers.mavlink.driver") is None:
        raise FleetError(f"vehicles.{name}.driver is \"mavlink\" but this installation has no MAVLink agent driver")
    module = importlib.import_module("vehicle_agent.drivers.mavlink.driver")
    driver: VehicleDriver = module.MavlinkVehicleDriver(name, cfg, clock_factory())
    return driver


def _parser() -> argparse.ArgumentParser:
    import os

    p = argparse.ArgumentParser(prog="fleet agent", description="One vehicle's agent (a Zenoh peer).")
    process_kit.add_common_args(p)
    p.add_argument("--vehicle", default=os.environ.get("FLEET_VEHICLE"), help="the vehicle (env FLEET_VEHICLE)")
    p.add_argument("--journal", help="the vehicle's journal folder (default OUT/journal/agent-NAME)")
    p.add_argument("--fresh", action="store_true",
                   help="set an existing journal aside (renamed, never deleted) and start the survey anew")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from fleet.transport.zenoh_config import agent_config
    from fleet.transport.zenoh_transport import ZenohTransport

    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    cfg = process_kit.config_from_args(args)
    name = args.vehicle
    if not name:
        raise ConfigError("no vehicle: give --vehicle NAME (or set FLEET_VEHICLE)")
    if name not in cfg.vehicles:
        raise ConfigError(f"--vehicle {name!r} is not in the config (vehicles: {', '.join(cfg.vehicles)})")
    keys = FleetKeys(cfg.runtime.fleet_id)
    ep = process_kit.router_endpoint(cfg, args.router)
    out = process_kit.out_dir(args.out)
    credentials = process_kit.credentials_for(cfg, args.credentials, name)  # the vehicle is its identity
    folder = Path(args.journal) if args.journal else (out / "journal" / f"agent-{name}" if out is not None else None)
    journal, contents, epoch = open_journal(
        cfg, JournalIdentity(kind="agent", name=name, mission=mission_id(cfg)), folder,
        code=code_fingerprint("fleet", "vehicle_agent"), fresh=args.fresh,
        epoch_wall_s=process_kit.parse_epoch(args.epoch), say=process_kit.say)
    if epoch is not None:  # the fleet's mission clock stamps this agent's log from the start
        process_kit.clock_from_epoch(cfg, epoch)
    try:
        config = functools.partial(agent_config, credentials=credentials, lease_ms=cfg.runtime.link_lease_ms)
        return _run(cfg, name, keys, ep, out, AgentSettings(journal=journal, resume=contents, epoch_wall_s=epoch),
                    config, ZenohTransport)
    finally:
        if journal is not None:
            journal.unlock()


def _run(cfg: Config, name: str, keys: FleetKeys, ep: str, out: Path | None, settings: AgentSettings,
         agent_config: Any, transport_cls: Any) -> int:
    epoch = settings.epoch_wall_s
    with process_kit.StopOnSignal() as sig, transport_cls(
        agent_config(vehicle=name, router=ep, shared_memory=cfg.runtime.shared_memory), name=f"agent-{name}"
    ) as transport:

        def clock_factory() -> Any:
            return process_kit.clock_from_epoch(cfg, epoch)  # None: a real vehicle on its own clock

        driver = make_driver(name, cfg, transport, keys, clock_factory)
        process_kit.say(f"agent {name}: driver {cfg.vehicles[name].driver}, router {ep}")
        clock = process_kit.clock_from_epoch(cfg, epoch) if epoch is not None else None
        settings = dataclasses.replace(settings, router_connected=transport.router_connected, clock=clock)
        agent = VehicleAgent(name, cfg, transport, driver, keys, settings=settings)
        with agent:
            finished = agent.run(sig.event)
            if not agent.has_core:
                process_kit.say(f"agent {name}: stopped before the vehicle was ready; no results")
                return 130
            res = agent.write(out) if out is not None else agent.result()
    s = res["summary"]
    process_kit.say(
        f"agent {name}: {'finished' if finished else 'stopped'} at {s['duration_s']:.0f} s, estimate covered "
        f"{s['estimate']['fraction_covered']:.3f}, complete: {s['complete']}, acomms sent {res['acomms']['sent']} "
        f"received {res['acomms']['received']}"
    )
    return 0
