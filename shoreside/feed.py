"""The dashboard's subscriber side: Zenoh callbacks into a bounded mailbox, drained by the render thread.

Concurrency: the transport's threads only call :meth:`TelemetryFeed._on_telemetry`, ``_on_counted`` and the
liveliness callbacks, which take ``_lock`` for a few dictionary operations and return: the dashboard never
blocks, decodes or renders in a Zenoh callback, so a slow or closed browser cannot slow the fleet.

* Telemetry (maps, graphs, plans, status, truth): newest wins per key, so at most one payload per vehicle
  and topic waits, whatever the rates.
* What is counted (packet events, fault answers, liveliness): a bounded FIFO; what a full one refuses is
  counted in :attr:`TelemetryFeed.dropped` and shown to the operator.

:meth:`drain` (render thread) decodes with a :class:`~fleet.wire.codec.MessageDecoder`, which counts
bad payloads (strict mode raises). :meth:`catch_up` queries the agents' latest-state queryables and the
emulator's applied faults, so a restarted dashboard shows the current state within one query.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.transport.port import Handle, Transport, TransportError
from fleet.wire.codec import MessageDecoder
from fleet.wire.messages import FaultsApplied, MapImage, PacketEvent, Plan, PoseGraph, Status, Truth

__all__ = ["FeedItem", "TelemetryFeed"]

_log = logging.getLogger(__name__)

_TOPIC_TYPES: dict[str, type] = {"map": MapImage, "graph": PoseGraph, "plan": Plan, "status": Status}

FeedItem = tuple[str, Any]
"""``("message", decoded message)`` or ``("alive", (key, joined))``."""


class TelemetryFeed:
    """Subscriptions of the dashboard and their mailbox (see the module docstring).

    Args:
        transport: An open transport (not closed by the feed).
        keys: The fleet's key expressions.
        counted_capacity: Capacity of the FIFO of counted items.
        strict: Rejections raise (None: from ``FLEET_STRICT``).
    """

    def __init__(
        self, transport: Transport, keys: FleetKeys, *, counted_capacity: int = 20000, strict: bool | None = None
    ) -> None:
        self.transport = transport
        self.keys = keys
        self._lock = threading.Lock()  # guards _latest, _counted, dropped, received_bytes
        self._latest: dict[str, bytes] = {}
        self._counted: deque[tuple[str, Any]] = deque()
        self._capacity = counted_capacity
        self.dropped: Counter[str] = Counter()
        self.received_bytes = 0
        self.rejections = RejectionCounter("dashboard", strict=strict)
        self._decoder = MessageDecoder(rejections=self.rejections)
        self._handles: list[Handle] = []
        self.on_wake: Callable[[], None] | None = None

    def start(self) -> TelemetryFeed:
        t, k = self.transport, self.keys
        self._handles.append(t.subscribe(k.all_telemetry, self._on_telemetry))
        self._handles.append(t.subscribe(k.all_truth, self._on_telemetry))
        self._handles.append(t.subscribe(k.emulator_events, self._on_counted))
        self._handles.append(t.subscribe(k.faults_applied, self._on_counted))
        self._handles.append(
            t.liveliness_subscribe(k.all_alive, lambda key: self._on_alive(key, True), lambda key: self._on_alive(key, False))
        )
        return self

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles.clear()

    # ------------------------------------------------------------------------------ callbacks

    def _on_telemetry(self, key: str, payload: bytes) -> None:
        with self._lock:
            if key in self._latest:
                self.dropped["telemetry_replaced"] += 1  # newest wins: not an error, shown as a rate
            self._latest[key] = payload
            self.received_bytes += len(payload)
        if self.on_wake is not None:
            self.on_wake()

    def _push(self, item: tuple[str, Any], size: int = 0) -> None:
        with self._lock:
            if len(self._counted) >= self._capacity:
                self.dropped["counted_queue_full"] += 1
                return
            self._counted.append(item)
            self.received_bytes += size

    def _on_counted(self, key: str, payload: bytes) -> None:
        self._push(("payload", (key, payload)), len(payload))

    def _on_alive(self, key: str, joined: bool) -> None:
        self._push(("alive", (key, joined)))

    # ------------------------------------------------------------------------------ render thread

    def catch_up(self, timeout_s: float = 2.0) -> int:
        """Query every latest state (agents' ``state/*``, applied faults) into the mailbox; replies received."""
        n = 0
        for selector in (self.keys.all_state, self.keys.faults_applied):
            try:
                replies = self.transport.get(selector, timeout_s=timeout_s)
            except TransportError as exc:
                _log.warning("catch-up query %s failed: %s", selector, exc)
                continue
            for key, payload in replies:
                n += 1
                if key == self.keys.faults_applied:
                    self._push(("payload", (key, payload)), len(payload))
                    continue
                live_key = key.replace("/state/", "/telemetry/", 1)
                with self._lock:
                    self._latest.setdefault(live_key, payload)  # a live update already waiting is newer
        return n

    def _expected(self, key: str) -> type | None:
        if key == self.keys.emulator_events:
            return PacketEvent
        if key == self.keys.faults_applied:
            return FaultsApplied
        if key.startswith(self.keys.root + "/sim/truth/"):
            return Truth
        return _TOPIC_TYPES.get(key.rsplit("/", 1)[-1])

    def drain(self) -> list[FeedItem]:
        """Everything waiting, decoded, counted items first in arrival order (bad payloads are counted)."""
        with self._lock:
            latest, self._latest = self._latest, {}
            counted = list(self._counted)
            self._counted.clear()
        out: list[FeedItem] = []
        for kind, item in counted:
            if kind == "alive":
                out.append(("alive", item))
                continue
            key, payload = item
            msg = self._decoder.decode(payload, self._expected(key))
            if msg is not None:
                out.append(("message", msg))
        for key, payload in latest.items():
            expected = self._expected(key)
            if expected is None:
                self.rejections.reject("unknown_topic", f"payload on {key!r}")
                continue
            msg = self._decoder.decode(payload, expected)
            if msg is None:
                continue
            vehicle = getattr(msg, "vehicle", None)
            name = self.keys.parse_vehicle(key) or key.rsplit("/", 1)[-1]
            if vehicle != name:
                self.rejections.reject("vehicle_mismatch", f"{vehicle!r} on {key!r}")
                continue
            out.append(("message", msg))
        return out

    def stats(self) -> dict[str, int]:
        with self._lock:
            return {"received_bytes": self.received_bytes, **self.dropped, "rejected": self.rejections.total}
