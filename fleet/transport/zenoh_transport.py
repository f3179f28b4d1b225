"""The :class:`~fleet.transport.port.Transport` of the distributed runtime: one ``zenoh.Session``.

Build its config with :mod:`fleet.transport.zenoh_config`. Zenoh is imported when a session starts, so
importing this module does not load it.
"""


from __future__ import annotations

import logging
import threading
from types import TracebackType
from typing import TYPE_CHECKING, Any, Self

if TYPE_CHECKING:  # zenoh is imported lazily: the in-memory path never needs it
    import zenoh

from fleet.transport.port import (
    Handle,
    KeyCallback,
    MessageCallback,
    QueryHandler,
    TransportError,
    _safe_call,
    validate_key,
    validate_key_expr,
)

__all__ = [
    "ZenohTransport",
]

_log = logging.getLogger(__name__)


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
        config: A ``zenoh.Config``, from :func:`fleet.transport.zenoh_config.agent_config` or
            :func:`fleet.transport.zenoh_config.router_config`.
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
