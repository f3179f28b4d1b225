"""The channel emulator process core: the fleet's Zenoh router with the acoustic channel model inside.

:class:`ChannelRouter` subscribes to every vehicle's ``acoustic/tx`` key, the simulator's truth keys and
``emulator/faults/set``; feeds the pure :class:`~channel_emulator.channel_model.ChannelModel`; and
publishes, per transmission, a :class:`~fleet.wire.messages.TxReport` on the sender's ``acoustic/rx``
key and, per copy, at its arrival time, a :class:`~fleet.wire.messages.AcousticRx` on the receiver's
``acoustic/rx`` key (unless dropped), with one :class:`~fleet.wire.messages.PacketEvent` per fate on
``emulator/events``. Fault commands are applied between transmissions and answered on
``emulator/faults/applied`` (also served as queryable latest state). On close it writes the traffic
summary (the model's counters and its own) as JSON.

Concurrency: one owner thread (``channel-router``) owns the model, the positions, the decoders and the
counters, and does all the publishing. Transport callbacks only push raw bytes onto bounded queues
(``_tx_queue``, ``_fault_queue``; what a full queue refuses is counted in ``callback_drops``) or, for truth, replace the newest
payload per vehicle (``_truth_lock`` guards that mailbox), then wake the owner. The owner waits on that
wake-up or until the model's next arrival (``next_due_s``, mapped to wall time through the clock's
``wall_time_of`` when it has one; else it polls every ``poll_s``).

Time stamping: the owner thread stamps each transmission when it takes it off the queue, in order, so
the model's clock never goes back. It uses the sender's declared send time (its TDMA slot start) when
that is at most ``max_send_lag_s`` old and not before anything the model has already done (else the time
of processing, counted): at a time scale of 10, 1 ms of Zenoh latency would otherwise bias every range by
15 m. Faults apply to transmissions taken after them.

Lateness: an arrival released after its due time is late by ``now - due`` (``lateness_s`` in the
summary, mission s: mean, p95, max). Part of that is not the router's: a transmission that reaches it
late (its sender published after its slot start) can make an arrival due before the router ever saw
it. ``scheduling_lateness_s`` counts only what is the router's own, from ``max(due, time it took the
transmission)``, and ``stats.arrival_due_on_receipt`` counts the copies that were already due then.

With ``threaded=False`` nothing runs by itself: the caller owns the model and calls :meth:`poll` (unit
tests with a manual clock).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import math
import pickle
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from channel_emulator.channel_model import ChannelCounters, ChannelModel, FaultSettings, RxEvent, TxEvent
from channel_emulator.loss_models import (
    BernoulliLoss,
    FieldLoss,
    GilbertElliottLoss,
    LossModel,
    RangeLoss,
    loss_from,
)
from fleet.clock import Clock
from fleet.errors import ConfigError, FleetError
from fleet.keys import FleetKeys, validate_name
from fleet.rejections import RejectionCounter
from fleet.transport.port import Handle, LatestState, Transport
from fleet.transport.zenoh_config import RouterSecurity
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import (
    AcousticRx,
    AcousticTx,
    FaultCommand,
    FaultsApplied,
    FaultSpec,
    LossSpec,
    PacketEvent,
    Truth,
    TxReport,
)

__all__ = [
    "ChannelRouter",
    "RouterError",
    "RouterSettings",
    "arrival_message",
]

_log = logging.getLogger(__name__)

Position = tuple[float, float, float]


class RouterError(FleetError):
    """The router's owner thread failed (the original error is the cause)."""


def _p95(samples: Sequence[float]) -> float:
    if not samples:
        return 0.0
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]


def _loss_spec(model: LossModel) -> LossSpec:
    kind = {
        BernoulliLoss: "bernoulli",
        GilbertElliottLoss: "gilbert",
        RangeLoss: "range",
        FieldLoss: "field",
    }[type(model)]
    params = tuple((f.name, float(getattr(model, f.name))) for f in dataclasses.fields(model))
    return LossSpec(kind=kind, params=params)  # type: ignore[arg-type]


def _fault_spec(s: FaultSettings) -> FaultSpec:
    return FaultSpec(
        link=s.link,
        both_ways=s.both_ways,
        loss=None if s.loss is None else _loss_spec(s.loss),
        rate=s.rate,
        blackout=s.blackout,
        range_limit_m=s.range_limit_m,
    )


def arrival_message(ev: RxEvent) -> AcousticRx:
    """What a receiver is handed for one copy that reached it (delivered, partial or range only)."""
    if ev.arrival_time_s is None or ev.fate == "dropped":
        raise ValueError(f"packet {ev.packet_id} to {ev.receiver} did not arrive ({ev.fate})")
    return AcousticRx(
        packet_id=ev.packet_id, sender=ev.sender, receiver=ev.receiver, fate=ev.fate, reason=ev.reason,
        send_time_s=ev.send_time_s, arrival_time_s=ev.arrival_time_s, rate=ev.rate, n_bytes=ev.n_bytes,
        airtime_s=ev.airtime_s, payload=ev.payload, frames=ev.frames, frame_mask=ev.frame_mask,
    )


@dataclass(frozen=True, kw_only=True, slots=True)
class RouterSettings:
    """How a :class:`ChannelRouter` runs (everything but what it routes and where).

    Attributes:
        shared_memory: Zenoh shared memory of the router session (with ``listen``).
        initial_positions: ``(east_m, north_m, depth_m)`` per vehicle until its first truth message.
        summary_path: Where :meth:`ChannelRouter.close` writes the traffic summary (JSON); None: nowhere.
        queue_size: Capacity of each inbound queue.
        threaded: Run the owner thread (else call :meth:`ChannelRouter.poll` yourself).
        max_send_lag_s: Oldest declared send time accepted, mission s before processing.
        idle_wait_s: Longest wait of the owner thread, wall s.
        poll_s: Poll period with pending arrivals when the clock has no ``wall_time_of``, wall s.
        strict: Rejections raise (None: from ``FLEET_STRICT``).
        name: Liveliness name (``alive/emulator/<name>``).
        security: The router's mutual TLS and access control by identity (with ``listen``); None: plain TCP.
        lease_ms: The router's link lease (with ``listen``), wall ms; None: Zenoh's 10 s.
        persist: Called on the owner thread with :meth:`ChannelRouter.snapshot` after every pass that
            changed the channel, before anything of that pass is published (the emulator's checkpoint:
            every count and fault that anyone has heard of survives a crash); None: nothing is kept.
    """

    shared_memory: bool = True
    initial_positions: Mapping[str, Sequence[float]] | None = None
    summary_path: str | Path | None = None
    queue_size: int = 4096
    threaded: bool = True
    max_send_lag_s: float = 5.0
    idle_wait_s: float = 0.05
    poll_s: float = 0.002
    strict: bool | None = None
    name: str = "emulator"
    security: RouterSecurity | None = None
    lease_ms: int | None = None
    persist: Callable[[bytes], None] | None = None


class ChannelRouter:
    """The channel emulator: Zenoh router session + acoustic channel model; a context manager.

    Args:
        model: The channel (owned by this router from now on).
        vehicles: Every vehicle name (others' transmissions and truth are rejected).
        clock: Mission time: a ``ScaledClock`` shared with the agents, or a manual clock in tests.
        keys: The fleet's key expressions.
        transport: A transport to use (not closed by the router); exclusive with ``listen``.
        listen: Open a Zenoh router session listening there (for example ``tcp/0.0.0.0:7447``),
            configured by :func:`fleet.transport.zenoh_config.router_settings`; closed by :meth:`close`.
        settings: How it runs (:class:`RouterSettings`).
    """

    def __init__(
        self,
        *,
        model: ChannelModel,
        vehicles: Sequence[str],
        clock: Clock,
        keys: FleetKeys,
        transport: Transport | None = None,
        listen: str | Sequence[str] | None = None,
        settings: RouterSettings | None = None,
    ) -> None:
        s = settings or RouterSettings()
        queue_size, strict, initial_positions = s.queue_size, s.strict, s.initial_positions
        if (transport is None) == (listen is None):
            raise ConfigError("the channel router needs exactly one of transport= or listen=")
        if not vehicles:
            raise ConfigError("the channel router needs at least one vehicle")
        if queue_size < 1:
            raise ConfigError(f"router queue_size must be >= 1, got {queue_size}")
        self._vehicles = tuple(validate_name(v, "vehicle name") for v in vehicles)
        self._model = model
        self._clock = clock
        self._keys = keys
        self._transport = transport
        self._listen = listen
        self._session = s  # shared_memory, security, lease_ms: the session start() opens with ``listen``
        self._owns_transport = transport is None
        self._summary_path = None if s.summary_path is None else Path(s.summary_path)
        self._threaded = s.threaded
        self._max_send_lag_s = s.max_send_lag_s
        self._idle_wait_s = s.idle_wait_s
        self._poll_s = s.poll_s
        self._name = validate_name(s.name, "emulator name")
        self._tx_keys = {keys.acoustic_tx(v): v for v in self._vehicles}
        self._truth_keys = {keys.truth(v): v for v in self._vehicles}

        # inbound, written by transport callbacks
        self._tx_queue: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=queue_size)
        self._fault_queue: queue.Queue[bytes] = queue.Queue(maxsize=queue_size)
        self._truth_lock = threading.Lock()  # guards _truth_inbox
        self._truth_inbox: dict[str, bytes] = {}
        self._stats_lock = threading.Lock()  # guards _callback_drops
        self._callback_drops: Counter[str] = Counter()
        self._wake = threading.Event()
        self._stop = threading.Event()

        # owned by the owner thread
        self.rejections = RejectionCounter("channel_router", strict=strict)
        self._decoder = MessageDecoder(rejections=self.rejections)
        self._positions: dict[str, Position] = {}
        for v, p in (initial_positions or {}).items():
            if v in self._vehicles:
                self._positions[v] = (float(p[0]), float(p[1]), float(p[2]))
        self._truth_t_s: dict[str, float] = {}
        self._last_now_s = -math.inf
        self._floor_s = -math.inf  # latest transmit stamp or released arrival: stamps never go below it
        self._stats: Counter[str] = Counter()
        self._lateness: collections.deque[float] = collections.deque(maxlen=100_000)
        self._sched_lateness: collections.deque[float] = collections.deque(maxlen=100_000)
        self._lateness_max_s = 0.0
        self._lateness_sum_s = 0.0
        self._sched_max_s = 0.0
        self._sched_sum_s = 0.0
        self._taken_at: dict[int, float] = {}  # packet id -> mission time the router took its transmission
        self._outbox: list[tuple[str, bytes]] = []  # this pass's publications, sent after the checkpoint
        self._persist = s.persist
        self._restored = False  # restored from a snapshot: copies due meanwhile are abandoned at the first poll

        self._handles: list[Handle] = []
        self._applied: LatestState | None = None
        self._thread: threading.Thread | None = None
        self._started = False
        self._closed = False
        self.failure: BaseException | None = None
        self._summary: dict[str, Any] | None = None

    # ------------------------------------------------------------------------------ lifecycle

    @property
    def transport(self) -> Transport:
        if self._transport is None:
            raise RouterError("the channel router is not started")
        return self._transport

    def start(self) -> Self:
        """Open the router session (with ``listen``), subscribe, announce liveliness, start the owner thread."""
        if self._started:
            return self
        self._started = True
        try:
            if self._transport is None:
                from fleet.transport.zenoh_config import router_config
                from fleet.transport.zenoh_transport import ZenohTransport

                assert self._listen is not None
                config = router_config(
                    listen=self._listen,
                    keys=self._keys,
                    vehicles=self._vehicles,
                    shared_memory=self._session.shared_memory,
                    security=self._session.security,
                    lease_ms=self._session.lease_ms,
                )
                self._transport = ZenohTransport(config, name="channel-router").start()
            t = self._transport
            self._applied = LatestState(t, self._keys.faults_applied)
            self._handles.append(t.subscribe(self._keys.all_acoustic_tx, self._on_tx))
            self._handles.append(t.subscribe(self._keys.all_truth, self._on_truth))
            self._handles.append(t.subscribe(self._keys.faults_set, self._on_fault))
            self._handles.append(t.declare_liveliness(self._keys.alive("emulator", self._name)))
            if self._threaded:
                self._thread = threading.Thread(target=self._run, name="channel-router", daemon=True)
                self._thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> dict[str, Any]:
        """Stop, unsubscribe, write the traffic summary, close an owned session; the summary (idempotent).

        Raises:
            RouterError: The owner thread failed (after everything is closed).
        """
        if self._closed:
            assert self._summary is not None
            return self._summary
        self._closed = True
        for h in self._handles:
            h.close()
        self._handles.clear()
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
            if self._thread.is_alive():  # pragma: no cover - a wedged publish
                _log.error("channel router thread did not stop within 30 s")
        if self._applied is not None:
            self._applied.close()
        self._summary = self.summary()
        if self._summary_path is not None:
            self._summary_path.parent.mkdir(parents=True, exist_ok=True)
            self._summary_path.write_text(json.dumps(self._summary, indent=2, sort_keys=True) + "\n")
        if self._owns_transport and self._transport is not None:
            self._transport.close()
        if self.failure is not None:
            raise RouterError(f"the channel router failed: {self.failure}") from self.failure
        return self._summary

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ------------------------------------------------------------------------------ callbacks

    def _on_tx(self, key: str, payload: bytes) -> None:
        try:
            self._tx_queue.put_nowait((key, payload))
        except queue.Full:
            with self._stats_lock:
                self._callback_drops["acoustic_tx_queue_full"] += 1
        self._wake.set()

    def _on_fault(self, key: str, payload: bytes) -> None:
        try:
            self._fault_queue.put_nowait(payload)
        except queue.Full:
            with self._stats_lock:
                self._callback_drops["faults_queue_full"] += 1
        self._wake.set()

    def _on_truth(self, key: str, payload: bytes) -> None:
        vehicle = self._truth_keys.get(key)
        if vehicle is None:
            with self._stats_lock:
                self._callback_drops["truth_unknown_vehicle"] += 1
            return
        with self._truth_lock:
            replaced = vehicle in self._truth_inbox
            self._truth_inbox[vehicle] = payload  # newest wins
        if replaced:  # counted, as every payload is (a flood shows up here)
            with self._stats_lock:
                self._callback_drops["truth_replaced"] += 1
        self._wake.set()

    # ---------------------------------------------------------------------------- owner thread

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._wake.clear()
                self.poll()
                self._wake.wait(self._wait_s())
        except BaseException as exc:
            _log.exception("channel router owner thread failed")
            self.failure = exc

    def _wait_s(self) -> float:
        due = self._model.next_due_s()
        if due is None:
            return self._idle_wait_s
        wall_time_of = getattr(self._clock, "wall_time_of", None)
        if wall_time_of is None:
            return self._poll_s
        return max(0.0, min(self._idle_wait_s, float(wall_time_of(due)) - time.time()))

    def poll(self) -> int:
        """One pass on the owner thread: truth, faults, transmissions, then arrivals due; the items handled."""
        now = max(self._clock.now_s(), self._last_now_s)
        self._last_now_s = now
        n = self._abandon_after_restore(now)
        n += self._ingest_truth()
        n += self._ingest_faults(now)
        n += self._ingest_tx(now)
        n += self._release(now)
        self._flush()
        return n

    def _ingest_truth(self) -> int:
        with self._truth_lock:
            inbox, self._truth_inbox = self._truth_inbox, {}
        for vehicle, payload in inbox.items():
            truth = self._decoder.decode(payload, Truth)
            if truth is None:
                continue
            if truth.vehicle != vehicle:
                self.rejections.reject("truth_vehicle_mismatch", f"{truth.vehicle!r} on {vehicle!r}'s key")
                continue
            if truth.t_s < self._truth_t_s.get(vehicle, -math.inf):
                self._stats["truth_out_of_order"] += 1
                continue
            self._truth_t_s[vehicle] = truth.t_s
            self._positions[vehicle] = (truth.east_m, truth.north_m, truth.depth_m)
        return len(inbox)

    def _ingest_faults(self, now: float) -> int:
        n = 0
        while True:
            try:
                payload = self._fault_queue.get_nowait()
            except queue.Empty:
                return n
            n += 1
            cmd = self._decoder.decode(payload, FaultCommand)
            if cmd is None:
                self._answer_faults("", ok=False, error="undecodable fault command", now=now)
                continue
            try:
                self._apply(cmd)
            except (ConfigError, ValueError) as exc:
                self._stats["faults_refused"] += 1
                self._answer_faults(cmd.request_id, ok=False, error=str(exc), now=now)
                continue
            if cmd.action != "show":
                self._stats["faults_applied"] += 1
            self._answer_faults(cmd.request_id, ok=True, error=None, now=now)

    def _apply(self, cmd: FaultCommand) -> None:
        if cmd.link is not None:
            for v in cmd.link:
                if v not in self._vehicles:
                    raise ConfigError(
                        f"faults.link names {v!r}, not a vehicle of this fleet ({', '.join(self._vehicles)})"
                    )
        if cmd.action == "show":
            return
        if cmd.action == "clear":
            if cmd.link is None:
                self._model.clear_faults()
            else:  # an empty setting of the scope replaces (so clears) that scope's settings
                self._model.apply_faults(FaultSettings(link=cmd.link, both_ways=cmd.both_ways))
            return
        loss: LossModel | None = None
        if cmd.loss_model is not None:
            p = 0.0 if cmd.loss_probability is None else cmd.loss_probability
            burst = 4.0 if cmd.burst_packets is None else cmd.burst_packets
            loss = loss_from(cmd.loss_model, p, burst_packets=burst)
        self._model.apply_faults(
            FaultSettings(
                link=cmd.link,
                both_ways=cmd.both_ways,
                loss=loss,
                rate=cmd.rate,
                blackout=cmd.blackout,
                range_limit_m=cmd.range_limit_m,
            )
        )

    def _answer_faults(self, request_id: str, *, ok: bool, error: str | None, now: float) -> None:
        msg = FaultsApplied(
            request_id=request_id,
            ok=ok,
            error=error,
            applied_at_s=now,
            active=tuple(_fault_spec(s) for s in self._model.faults),
        )
        data = encode(msg)
        self._send(self._keys.faults_applied, data)
        if self._applied is not None:
            self._applied.update(self._keys.faults_applied, data)
        _log.info("faults %s at %.3f s: %s", "applied" if ok else "refused", now, error or msg.active)

    def _ingest_tx(self, now: float) -> int:
        n = 0
        while True:
            try:
                key, payload = self._tx_queue.get_nowait()
            except queue.Empty:
                return n
            n += 1
            sender = self._tx_keys.get(key)
            if sender is None:
                self.rejections.reject("unknown_vehicle", f"transmission on {key!r}")
                continue
            msg = self._decoder.decode(payload, AcousticTx)
            if msg is None:
                continue
            self._transmit(sender, msg, now)

    def _stamp(self, declared_s: float | None, now: float) -> float:
        if declared_s is None:
            return max(now, self._floor_s)
        if declared_s < now - self._max_send_lag_s:
            self._stats["stale_send_time"] += 1
            return max(now, self._floor_s)
        if declared_s < self._floor_s:
            self._stats["clamped_send_time"] += 1
        return max(min(declared_s, now), self._floor_s)

    def _transmit(self, sender: str, msg: AcousticTx, now: float) -> None:
        t = self._stamp(msg.send_time_s, now)
        tx = self._model.transmit(sender, t, msg.payload, self._positions, rate=msg.rate)
        self._floor_s = max(self._floor_s, t)
        if tx.accepted and tx.receivers:
            self._taken_at[tx.packet_id] = now
            if len(self._taken_at) > 20_000:  # far older than any copy still on the water
                for pid in list(self._taken_at)[:10_000]:
                    del self._taken_at[pid]
        self._stats["tx_processed"] += 1
        report = TxReport(
            seq=msg.seq,
            packet_id=tx.packet_id,
            sender=sender,
            accepted=tx.accepted,
            reason=tx.reason,
            send_time_s=tx.send_time_s,
            rate=tx.rate,
            n_bytes=tx.n_bytes,
            n_frames=tx.n_frames,
            airtime_s=tx.airtime_s,
            receivers=tx.receivers,
        )
        self._send(self._keys.acoustic_rx(sender), encode(report))
        self._publish_event(self._tx_event(tx, now))

    def _tx_event(self, tx: TxEvent, now: float) -> PacketEvent:
        return PacketEvent(
            kind="tx",
            packet_id=tx.packet_id,
            sender=tx.sender,
            receiver=None,
            fate="accepted" if tx.accepted else "refused",
            reason=tx.reason,
            send_time_s=tx.send_time_s,
            due_time_s=None,
            published_s=now,
            rate=tx.rate,
            n_bytes=tx.n_bytes,
            airtime_s=tx.airtime_s,
        )

    def _release(self, now: float) -> int:
        events = self._model.due(now)
        for ev in events:
            self._floor_s = max(self._floor_s, ev.due_time_s)
            late = max(0.0, now - ev.due_time_s)
            self._lateness_max_s = max(self._lateness_max_s, late)
            self._lateness_sum_s += late
            self._lateness.append(late)
            taken = self._taken_at.get(ev.packet_id, -math.inf)
            if taken > ev.due_time_s:
                self._stats["arrival_due_on_receipt"] += 1
            sched = max(0.0, now - max(ev.due_time_s, taken))
            self._sched_max_s = max(self._sched_max_s, sched)
            self._sched_sum_s += sched
            self._sched_lateness.append(sched)
            self._stats["arrivals_released"] += 1
            if ev.fate != "dropped":
                self._publish_arrival(ev)
            self._publish_event(
                PacketEvent(
                    kind="rx",
                    packet_id=ev.packet_id,
                    sender=ev.sender,
                    receiver=ev.receiver,
                    fate=ev.fate,
                    reason=ev.reason,
                    send_time_s=ev.send_time_s,
                    due_time_s=ev.due_time_s,
                    published_s=now,
                    rate=ev.rate,
                    n_bytes=ev.n_bytes,
                    airtime_s=ev.airtime_s,
                    range_3d_true_m=ev.range_3d_true_m,
                )
            )
        return len(events)

    def _publish_arrival(self, ev: RxEvent) -> None:
        assert ev.arrival_time_s is not None and ev.fate != "dropped"
        msg = arrival_message(ev)
        self._send(self._keys.acoustic_rx(ev.receiver), encode(msg))
        self._stats["rx_published"] += 1

    def _publish_event(self, event: PacketEvent) -> None:
        self._send(self._keys.emulator_events, encode(event))
        self._stats["events_published"] += 1

    def _send(self, key: str, data: bytes) -> None:
        self._outbox.append((key, data))

    def _flush(self) -> None:
        """Checkpoint the pass's changes (when persisting), then publish what the pass produced."""
        if not self._outbox:
            return
        if self._persist is not None:
            self._persist(self.snapshot())
        out, self._outbox = self._outbox, []
        for key, data in out:
            self.transport.publish(key, data, reliable=True)

    # -------------------------------------------------------------------------------- checkpoints

    _SNAPSHOT_FIELDS = ("_positions", "_truth_t_s", "_last_now_s", "_floor_s", "_stats", "_lateness_max_s",
                        "_lateness_sum_s", "_sched_max_s", "_sched_sum_s")  # not the lateness samples

    def snapshot(self) -> bytes:
        """The channel's state (model, counters, faults, copies on the water) as bytes (owner thread)."""
        state = {name: getattr(self, name) for name in self._SNAPSHOT_FIELDS}
        state["model"] = self._model
        state["rejected"] = dict(self.rejections.counts)
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    def restore(self, data: bytes) -> None:
        """Take up a :meth:`snapshot` (before :meth:`start`). Copies that were due while the emulator was
        down are dropped ``emulator_down`` at the first pass.

        Raises:
            RouterError: ``data`` is not a snapshot of this fleet's channel.
        """
        try:
            state = pickle.loads(data)
            model = state["model"]
        except Exception as exc:
            raise RouterError(f"the emulator's checkpoint does not load: {type(exc).__name__}: {exc}") from exc
        if not isinstance(model, ChannelModel) or set(state["_positions"]) - set(self._vehicles):
            raise RouterError("the emulator's checkpoint is not of this fleet's channel")
        self._model = model
        for name in self._SNAPSHOT_FIELDS:
            setattr(self, name, state[name])
        self.rejections.counts.update(state["rejected"])
        self._restored = True

    def _abandon_after_restore(self, now: float) -> int:
        if not self._restored:
            return 0
        self._restored = False
        events = self._model.abandon(now)
        for ev in events:
            self._stats["abandoned_on_restart"] += 1
            self._publish_event(PacketEvent(
                kind="rx", packet_id=ev.packet_id, sender=ev.sender, receiver=ev.receiver, fate=ev.fate,
                reason=ev.reason, send_time_s=ev.send_time_s, due_time_s=ev.due_time_s, published_s=now,
                rate=ev.rate, n_bytes=ev.n_bytes, airtime_s=ev.airtime_s, range_3d_true_m=ev.range_3d_true_m))
        if self._model.faults:  # the faults in force are served again, for `fleet faults show`
            self._answer_faults("restored", ok=True, error=None, now=now)
        return len(events)

    # -------------------------------------------------------------------------------- results

    def next_due_s(self) -> float | None:
        """Mission time of the next arrival the model holds, s (for a caller that drives :meth:`poll`)."""
        return self._model.next_due_s()

    @property
    def counters(self) -> ChannelCounters:
        """The model's counters (read them from the owner thread, or once closed)."""
        return self._model.counters

    @property
    def positions(self) -> dict[str, Position]:
        """Latest true position per vehicle (owner thread, or once closed)."""
        return dict(self._positions)

    def summary(self) -> dict[str, Any]:
        """The traffic summary: the model's counters and the router's own (owner thread, or once closed)."""
        with self._stats_lock:
            callback_drops = dict(sorted(self._callback_drops.items()))
        released = self._stats["arrivals_released"]
        return {
            "traffic": self._model.counters.as_dict(),
            "router": {
                "vehicles": list(self._vehicles),
                "stats": dict(sorted(self._stats.items())),
                "callback_drops": callback_drops,
                "rejected": self.rejections.as_dict(),
                "lateness_s": {
                    "max": self._lateness_max_s,
                    "mean": self._lateness_sum_s / released if released else 0.0,
                    "p95": _p95(self._lateness),
                },
                "scheduling_lateness_s": {
                    "max": self._sched_max_s,
                    "mean": self._sched_sum_s / released if released else 0.0,
                    "p95": _p95(self._sched_lateness),
                },
                "faults_active": [dataclasses.asdict(_fault_spec(s)) for s in self._model.faults],
            },
        }
