"""The publish/subscribe boundary of every process: a :class:`Transport` protocol and two implementations.

* :class:`ZenohTransport` wraps one ``zenoh.Session`` (the distributed runtime). Build its config with
  :mod:`fleet.zenoh_config`.
* :class:`InMemoryBus` with one :class:`InMemoryTransport` per simulated process: the same semantics in
  one process, deterministic, no sockets (the in-process runner and the unit tests; house style 2).

Semantics shared by both:

* ``publish(key, payload, reliable=...)``: ``key`` is a concrete key (no wildcards). ``reliable=True`` for
  what is counted (acoustic packets, events, fault settings): Zenoh reliable channel with congestion
  control *block*. ``reliable=False`` for telemetry, newest wins: best effort, *drop* under congestion
  (house style 12). In memory both are delivered.
* ``subscribe(key_expr, callback)``: ``callback(key, payload)`` for every publication whose key matches
  ``key_expr`` (``*`` one chunk, ``**`` any number of chunks), the process's own publications included.
  Callbacks run on the transport's threads: they must only enqueue (house style 10) and never raise.
* ``declare_liveliness(key)`` announces this process until the handle or the transport is closed;
  ``liveliness_subscribe(key_expr, on_join, on_leave)`` reports tokens appearing and disappearing,
  tokens already present included (as joins).
* ``declare_queryable(key_expr, handler)`` answers ``get(selector)`` with ``handler(selector)``, an
  iterable of ``(key, payload)`` replies, each key inside the selector: the latest state of something,
  for a process that starts late (:class:`LatestState` does the bookkeeping).

Every ``subscribe``/``declare_*`` returns a :class:`Handle` whose ``close()`` is idempotent; closing the
transport closes all of them.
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
from typing import TYPE_CHECKING, Any, Protocol, Self

from fleet.errors import FleetError

if TYPE_CHECKING:  # zenoh is imported lazily: the in-memory path never needs it
    import zenoh

__all__ = [
    "Handle",
    "InMemoryBus",
    "InMemoryTransport",
    "KeyCallback",
    "LatestState",
    "MessageCallback",
    "QueryHandler",
    "Transport",
    "TransportError",
    "ZenohTransport",
    "key_expr_intersects",
    "validate_key",
    "validate_key_expr",
]

_log = logging.getLogger(__name__)

MessageCallback = Callable[[str, bytes], None]
"""``callback(key, payload)`` for one received publication."""
KeyCallback = Callable[[str], None]
"""``callback(key)`` for a liveliness token that joined or left."""
QueryHandler = Callable[[str], Iterable[tuple[str, bytes]]]
"""``handler(selector)`` returns the replies ``(key, payload)`` to one query."""


class TransportError(FleetError):
    """The transport could not be opened or used (a foreign Zenoh error, translated at the boundary)."""


class Handle(Protocol):
    """A declaration (subscription, token, queryable) that lives until closed."""

    def close(self) -> None: ...


class Transport(Protocol):
    """What a process needs from the network. See the module docstring for the semantics."""

    def publish(self, key: str, payload: bytes, reliable: bool) -> None: ...

    def subscribe(self, key_expr: str, callback: MessageCallback) -> Handle: ...

    def declare_liveliness(self, key: str) -> Handle: ...

    def liveliness_subscribe(self, key_expr: str, on_join: KeyCallback, on_leave: KeyCallback) -> Handle: ...

    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Handle: ...

    def get(self, selector: str, *, timeout_s: float = 2.0) -> list[tuple[str, bytes]]: ...

    def close(self) -> None: ...


# ----------------------------------------------------------------------------------- key expressions


def validate_key_expr(key_expr: str) -> str:
    """A key expression: non-empty ``/``-separated chunks, ``*`` and ``**`` only as whole chunks.

    Raises:
        ValueError: Empty chunks, a leading or trailing ``/``, ``$``, ``?``, ``#``, or a ``*`` inside a chunk.
    """
    if not isinstance(key_expr, str) or not key_expr:
        raise ValueError(f"key expression must be a non-empty string, got {key_expr!r}")
    for chunk in key_expr.split("/"):
        if not chunk:
            raise ValueError(f"key expression {key_expr!r} has an empty chunk")
        if any(c in chunk for c in "$?#"):
            raise ValueError(f"key expression {key_expr!r} contains '$', '?' or '#'")
        if "*" in chunk and chunk not in ("*", "**"):
            raise ValueError(f"key expression {key_expr!r}: '*' must be a whole chunk")
    return key_expr


def validate_key(key: str) -> str:
    """A concrete key (a key expression without wildcards), as publications and tokens need.

    Raises:
        ValueError: Not a key expression, or it has a wildcard.
    """
    validate_key_expr(key)
    if "*" in key:
        raise ValueError(f"{key!r} is a wildcard expression; publish to a concrete key")
    return key


@functools.lru_cache(maxsize=4096)
def _chunks_intersect(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a:
        return all(c == "**" for c in b)
    if not b:
        return all(c == "**" for c in a)
    if a[0] == "**":
        return _chunks_intersect(a[1:], b) or _chunks_intersect(a, b[1:])
    if b[0] == "**":
        return _chunks_intersect(a, b[1:]) or _chunks_intersect(a[1:], b)
    if a[0] == b[0] or a[0] == "*" or b[0] == "*":
        return _chunks_intersect(a[1:], b[1:])
    return False


def key_expr_intersects(a: str, b: str) -> bool:
    """Whether some concrete key matches both expressions (Zenoh's ``KeyExpr.intersects``)."""
    return _chunks_intersect(tuple(a.split("/")), tuple(b.split("/")))


# ---------------------------------------------------------------------------------------- handles


class _CallbackHandle:
    """A handle whose ``close()`` runs ``on_close`` once."""

    def __init__(self, on_close: Callable[[], None]) -> None:
        self._on_close: Callable[[], None] | None = on_close
        self._lock = threading.Lock()  # guards _on_close (close may race from two threads)

    def close(self) -> None:
        with self._lock:
            fn, self._on_close = self._on_close, None
        if fn is not None:
            fn()

    @property
    def closed(self) -> bool:
        return self._on_close is None


def _safe_call(fn: Callable[..., None], *args: Any) -> None:
    """Run a user callback; a callback must not raise, so an exception is logged, not propagated."""
    try:
        fn(*args)
    except Exception:
        _log.exception("transport callback %r raised; it must only enqueue", fn)


# ------------------------------------------------------------------------------------------ latest


class LatestState:
    """The latest payload per key, served to ``get`` through a queryable (a late joiner catches up).

    Thread-safe: ``update`` from the owner thread, replies from the transport's threads.

    Args:
        transport: Where to declare the queryable.
        key_expr: The keys served (each ``update`` key must be inside it).
    """

    def __init__(self, transport: Transport, key_expr: str) -> None:
        self._key_expr = validate_key_expr(key_expr)
        self._lock = threading.Lock()  # guards _latest
        self._latest: dict[str, bytes] = {}
        self._handle = transport.declare_queryable(key_expr, self._reply)

    def update(self, key: str, payload: bytes) -> None:
        """Replace the state served for ``key``."""
        if not key_expr_intersects(self._key_expr, validate_key(key)):
            raise ValueError(f"{key!r} is outside the served key expression {self._key_expr!r}")
        with self._lock:
            self._latest[key] = bytes(payload)

    def _reply(self, selector: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(k, v) for k, v in sorted(self._latest.items()) if key_expr_intersects(selector, k)]

    def close(self) -> None:
        self._handle.close()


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


# ------------------------------------------------------------------------------------------- zenoh


class _ZenohHandle:
    """Undeclares a Zenoh entity (subscriber, token, queryable) once."""

    def __init__(self, entity: Any) -> None:
        self._entity: Any = entity
        self._lock = threading.Lock()  # guards _entity

    def close(self) -> None:
        with self._lock:
            entity, self._entity = self._entity, None
        if entity is None:
            return
        try:
            entity.undeclare()
        except Exception as exc:  # the session may already be closed: then it is undeclared anyway
            _log.debug("undeclare after session close: %s", exc)


class ZenohTransport:
    """:class:`Transport` over one ``zenoh.Session``; a context manager.

    Concurrency: Zenoh runs subscriber, liveliness and query callbacks on its own threads; the callbacks
    given here must only enqueue (house style 10). One publisher is declared per ``(key, reliable)`` on
    first use and cached (the lock guards the cache). ``publish`` never waits for a router: with nobody
    connected a publication is simply not sent.

    Args:
        config: A ``zenoh.Config``, from :func:`fleet.zenoh_config.agent_config` or
            :func:`fleet.zenoh_config.router_config`.
        name: For logs only.
    """

    def __init__(self, config: zenoh.Config, name: str = "") -> None:
        self._config = config
        self.name = name
        self._session: zenoh.Session | None = None
        self._lock = threading.Lock()  # guards _publishers and _handles
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}
        self._handles: list[_ZenohHandle] = []

    # lifecycle ---------------------------------------------------------------------------------

    def start(self) -> Self:
        """Open the session (returns at once for a peer whose router is not up yet; it keeps retrying).

        Raises:
            TransportError: Zenoh refused to open (for example, a router's listen port is taken).
        """
        if self._session is not None:
            return self
        import zenoh

        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open Zenoh session {self.name!r}: {exc}") from exc
        return self

    def close(self) -> None:
        """Close the session (undeclares everything; tokens leave); idempotent."""
        session, self._session = self._session, None
        with self._lock:
            self._publishers.clear()
            handles, self._handles = self._handles, []
        for h in handles:
            h.close()
        if session is not None:
            try:
                session.close()
            except Exception as exc:
                _log.warning("closing Zenoh session %r: %s", self.name, exc)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        """The open session (for diagnostics such as ``session.info.routers_zid()``)."""
        if self._session is None:
            raise TransportError(f"Zenoh transport {self.name!r} is not open")
        return self._session

    def router_connected(self) -> bool:
        """Whether the session currently reaches a router (an agent may report it in its status)."""
        return bool(self.session.info.routers_zid())

    def _keep(self, entity: Any) -> Handle:
        h = _ZenohHandle(entity)
        with self._lock:
            self._handles.append(h)
        return h

    # Transport ---------------------------------------------------------------------------------

    def publish(self, key: str, payload: bytes, reliable: bool) -> None:
        """Publish; reliable: reliable channel, block on congestion; else best effort, drop (newest wins).

        Raises:
            TransportError: The session is closed, or Zenoh refused the publication.
        """
        import zenoh

        session = self.session
        try:
            with self._lock:
                pub = self._publishers.get((key, reliable))
                if pub is None:
                    validate_key(key)
                    pub = session.declare_publisher(
                        key,
                        reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
                        congestion_control=(
                            zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
                        ),
                    )
                    self._publishers[(key, reliable)] = pub
            pub.put(payload)
        except zenoh.ZError as exc:
            raise TransportError(f"publish on {key!r} failed: {exc}") from exc

    def subscribe(self, key_expr: str, callback: MessageCallback) -> Handle:
        import zenoh

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                _safe_call(callback, str(sample.key_expr), sample.payload.to_bytes())

        try:
            return self._keep(self.session.declare_subscriber(validate_key_expr(key_expr), on_sample))
        except zenoh.ZError as exc:
            raise TransportError(f"subscribe to {key_expr!r} failed: {exc}") from exc

    def declare_liveliness(self, key: str) -> Handle:
        import zenoh

        try:
            return self._keep(self.session.liveliness().declare_token(validate_key(key)))
        except zenoh.ZError as exc:
            raise TransportError(f"liveliness token {key!r} failed: {exc}") from exc

    def liveliness_subscribe(self, key_expr: str, on_join: KeyCallback, on_leave: KeyCallback) -> Handle:
        import zenoh

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            _safe_call(on_join if sample.kind == zenoh.SampleKind.PUT else on_leave, key)

        try:
            sub = self.session.liveliness().declare_subscriber(
                validate_key_expr(key_expr), on_sample, history=True
            )
        except zenoh.ZError as exc:
            raise TransportError(f"liveliness subscription {key_expr!r} failed: {exc}") from exc
        return self._keep(sub)

    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Handle:
        import zenoh

        def on_query(query: zenoh.Query) -> None:
            try:
                for key, payload in handler(str(query.key_expr)):
                    query.reply(key, payload)
            except Exception:
                _log.exception("queryable %r failed to answer %s", key_expr, query.selector)

        try:
            return self._keep(self.session.declare_queryable(validate_key_expr(key_expr), on_query))
        except zenoh.ZError as exc:
            raise TransportError(f"queryable {key_expr!r} failed: {exc}") from exc

    def get(self, selector: str, *, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        """Replies ``(key, payload)`` from every matching queryable, waiting at most ``timeout_s``."""
        import zenoh

        try:
            replies = self.session.get(validate_key_expr(selector), timeout=timeout_s)
            out: list[tuple[str, bytes]] = []
            for reply in replies:
                sample = reply.ok
                if sample is not None:
                    out.append((str(sample.key_expr), sample.payload.to_bytes()))
            return out
        except zenoh.ZError as exc:
            raise TransportError(f"get {selector!r} failed: {exc}") from exc
