"""The publish/subscribe boundary of every process: a :class:`Transport` protocol and two implementations.

* :class:`ZenohTransport` wraps one ``zenoh.Session`` (the distributed runtime). Build its config with
  :mod:`fleet.transport.zenoh_config`.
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

import functools
import logging
import threading
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, Protocol

from fleet.errors import FleetError

if TYPE_CHECKING:  # zenoh is imported lazily: the in-memory path never needs it
    pass

__all__ = [
    "Handle",
    "KeyCallback",
    "LatestState",
    "MessageCallback",
    "QueryHandler",
    "Transport",
    "TransportError",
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
