"""An in-process message bus with Zenoh's matching semantics: the :class:`~fleet.transport.port.Transport`
of the in-process runner and the unit tests (deterministic, no sockets; house style 2).
"""


from __future__ import annotations

import collections
import functools
import itertools
import logging
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Self

if TYPE_CHECKING:  # zenoh is imported lazily: the in-memory path never needs it
    pass

from fleet.transport.port import (
    Handle,
    KeyCallback,
    MessageCallback,
    QueryHandler,
    TransportError,
    _CallbackHandle,
    _safe_call,
    key_expr_intersects,
    validate_key,
    validate_key_expr,
)

__all__ = [
    "InMemoryBus",
    "InMemoryTransport",
]

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------- in memory


@dataclass(slots=True)
class _Sub:
    order: int
    key_expr: str
    callback: MessageCallback
    owner: InMemoryTransport


@dataclass(slots=True)
class _LiveSub:
    order: int
    key_expr: str
    on_join: KeyCallback
    on_leave: KeyCallback
    owner: InMemoryTransport


@dataclass(slots=True)
class _Queryable:
    order: int
    key_expr: str
    handler: QueryHandler
    owner: InMemoryTransport


class InMemoryBus:
    """An in-process message bus with Zenoh's matching semantics, deterministic.

    Delivery is FIFO and run to completion: a publication is queued; the first ``publish`` (or
    :meth:`pump`) that finds the bus idle delivers every queued message in order, each to the matching
    subscribers in the order they subscribed. A callback that publishes does not recurse: its message
    is queued behind the one being delivered. So the same sequence of calls always yields the same
    sequence of callbacks.

    Threads: any thread may publish; callbacks run on whichever thread is delivering at the time (the
    lock guards the queue and the registries, never a callback).

    Args:
        deferred: Queue publications until :meth:`pump` instead of delivering them at once.
    """

    def __init__(self, *, deferred: bool = False) -> None:
        self.deferred = deferred
        self._lock = threading.Lock()  # guards _queue, _dispatching and the registries below
        self._queue: collections.deque[Callable[[], None]] = collections.deque()
        self._dispatching = False
        self._order = itertools.count()
        self._subs: list[_Sub] = []
        self._live_subs: list[_LiveSub] = []
        self._tokens: dict[int, tuple[str, InMemoryTransport]] = {}
        self._queryables: list[_Queryable] = []
        self.published = 0

    def transport(self, name: str = "") -> InMemoryTransport:
        """A new session on this bus (one per simulated process)."""
        return InMemoryTransport(self, name)

    # delivery ----------------------------------------------------------------------------------

    def _enqueue(self, jobs: Iterable[Callable[[], None]]) -> None:
        with self._lock:
            self._queue.extend(jobs)
            if self._dispatching or self.deferred:
                return
            self._dispatching = True
        self._drain()

    def _drain(self) -> int:
        n = 0
        while True:
            with self._lock:
                if not self._queue:
                    self._dispatching = False
                    return n
                job = self._queue.popleft()
            job()
            n += 1

    def pump(self) -> int:
        """Deliver everything queued (also what callbacks publish meanwhile); the number of jobs run.

        Returns 0 without delivering when another thread is delivering at the moment.
        """
        with self._lock:
            if self._dispatching:
                return 0
            self._dispatching = True
        return self._drain()

    @property
    def queued(self) -> int:
        """Jobs (publications, liveliness changes) waiting for delivery."""
        with self._lock:
            return len(self._queue)

    def _publish(self, key: str, payload: bytes) -> None:
        def deliver() -> None:
            with self._lock:
                subs = [s for s in self._subs if key_expr_intersects(s.key_expr, key)]
            for s in subs:
                _safe_call(s.callback, key, payload)

        with self._lock:
            self.published += 1
        self._enqueue([deliver])

    # subscriptions -----------------------------------------------------------------------------

    def _subscribe(
        self, owner: InMemoryTransport, key_expr: str, callback: MessageCallback
    ) -> _CallbackHandle:
        with self._lock:
            sub = _Sub(next(self._order), validate_key_expr(key_expr), callback, owner)
            self._subs.append(sub)

        def remove() -> None:
            with self._lock:
                if sub in self._subs:
                    self._subs.remove(sub)

        return _CallbackHandle(remove)

    # liveliness --------------------------------------------------------------------------------

    def _liveliness_jobs(self, key: str, joined: bool) -> list[Callable[[], None]]:
        # caller holds the lock; subscribers are chosen when the change happens
        subs = [s for s in self._live_subs if key_expr_intersects(s.key_expr, key)]
        return [functools.partial(_safe_call, s.on_join if joined else s.on_leave, key) for s in subs]

    def _declare_token(self, owner: InMemoryTransport, key: str) -> _CallbackHandle:
        validate_key(key)
        with self._lock:
            token = next(self._order)
            self._tokens[token] = (key, owner)
            jobs = self._liveliness_jobs(key, True)
        self._enqueue(jobs)

        def undeclare() -> None:
            with self._lock:
                if self._tokens.pop(token, None) is None:
                    return
                leave = self._liveliness_jobs(key, False)
            self._enqueue(leave)

        return _CallbackHandle(undeclare)

    def _liveliness_subscribe(
        self, owner: InMemoryTransport, key_expr: str, on_join: KeyCallback, on_leave: KeyCallback
    ) -> _CallbackHandle:
        with self._lock:
            sub = _LiveSub(next(self._order), validate_key_expr(key_expr), on_join, on_leave, owner)
            self._live_subs.append(sub)
            present = [k for _, (k, _) in sorted(self._tokens.items()) if key_expr_intersects(key_expr, k)]
        self._enqueue([functools.partial(_safe_call, on_join, k) for k in present])

        def remove() -> None:
            with self._lock:
                if sub in self._live_subs:
                    self._live_subs.remove(sub)

        return _CallbackHandle(remove)

    # queries -----------------------------------------------------------------------------------

    def _declare_queryable(
        self, owner: InMemoryTransport, key_expr: str, handler: QueryHandler
    ) -> _CallbackHandle:
        with self._lock:
            q = _Queryable(next(self._order), validate_key_expr(key_expr), handler, owner)
            self._queryables.append(q)

        def remove() -> None:
            with self._lock:
                if q in self._queryables:
                    self._queryables.remove(q)

        return _CallbackHandle(remove)

    def _get(self, selector: str) -> list[tuple[str, bytes]]:
        validate_key_expr(selector)
        with self._lock:
            targets = [q for q in self._queryables if key_expr_intersects(q.key_expr, selector)]
        replies: list[tuple[str, bytes]] = []
        for q in targets:
            try:
                answer = list(q.handler(selector))
            except Exception:
                _log.exception("queryable %r raised on %r", q.key_expr, selector)
                continue
            for key, payload in answer:
                if key_expr_intersects(selector, key):
                    replies.append((key, bytes(payload)))
                else:  # Zenoh refuses a reply outside the query's key expression too
                    _log.warning(
                        "queryable %r replied %r outside selector %r; dropped", q.key_expr, key, selector
                    )
        return replies


class InMemoryTransport:
    """One process's session on an :class:`InMemoryBus`; implements :class:`Transport`.

    Args:
        bus: The shared bus.
        name: For logs only.
    """

    def __init__(self, bus: InMemoryBus, name: str = "") -> None:
        self.bus = bus
        self.name = name
        self._lock = threading.Lock()  # guards _handles and _closed
        self._handles: list[_CallbackHandle] = []
        self._closed = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError(f"in-memory transport {self.name!r} is closed")

    def _keep(self, handle: _CallbackHandle) -> _CallbackHandle:
        with self._lock:
            if self._closed:
                handle.close()
                raise TransportError(f"in-memory transport {self.name!r} is closed")
            if len(self._handles) >= 64:  # forget handles already closed by their owner
                self._handles = [h for h in self._handles if not h.closed]
            self._handles.append(handle)
        return handle

    def publish(self, key: str, payload: bytes, reliable: bool) -> None:
        """Queue ``payload`` for every matching subscriber (``reliable`` is irrelevant in memory)."""
        self._check_open()
        validate_key(key)
        self.bus._publish(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: MessageCallback) -> Handle:
        self._check_open()
        return self._keep(self.bus._subscribe(self, key_expr, callback))

    def declare_liveliness(self, key: str) -> Handle:
        self._check_open()
        return self._keep(self.bus._declare_token(self, key))

    def liveliness_subscribe(self, key_expr: str, on_join: KeyCallback, on_leave: KeyCallback) -> Handle:
        self._check_open()
        return self._keep(self.bus._liveliness_subscribe(self, key_expr, on_join, on_leave))

    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Handle:
        self._check_open()
        return self._keep(self.bus._declare_queryable(self, key_expr, handler))

    def get(self, selector: str, *, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        """Replies of every matching queryable, in declaration order (handlers run on this thread)."""
        self._check_open()
        return self.bus._get(selector)

    def close(self) -> None:
        """Close every declaration (tokens leave) and refuse further use; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
        for h in handles:
            h.close()
