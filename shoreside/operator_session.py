"""The fault console's own Zenoh session, as an operator identity: the dashboard itself may not change the channel.

The router lets only an operator's certificate publish fault commands (:mod:`fleet.transport.access_control`),
so the dashboard publishes them through a second session, a client with the operator's credential (the
operator the login names: ``runtime.dashboard_operator``, default the first of ``runtime.operators``).
A client cannot open while its router is down (Zenoh 1.10.2), so :class:`OperatorSession` opens it from a
thread of its own, retrying every ``retry_s``; until then :meth:`publish` raises
:class:`~fleet.transport.port.TransportError` (the console says the command was not sent). Once open,
Zenoh reconnects it by itself.

Concurrency: the opening thread writes ``_transport`` once under ``_lock``; :meth:`publish` is called
from viser's callback threads and reads it under the same lock.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from fleet.credentials import Credentials
from fleet.transport.port import TransportError

__all__ = ["OperatorSession"]

_log = logging.getLogger(__name__)


class OperatorSession:
    """A client session as one operator, opened in the background; a context manager.

    Args:
        router: The router endpoint.
        credentials: The operator's credential (None with ``runtime.security = "none"``).
        retry_s: Wall seconds between attempts to open while no router answers.
    """

    def __init__(self, router: str, credentials: Credentials | None, *, retry_s: float = 1.0) -> None:
        self.router = router
        self.operator = credentials.identity if credentials is not None else "operator (no identity)"
        self._credentials = credentials
        self._retry_s = retry_s
        self._lock = threading.Lock()  # guards _transport
        self._transport: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.attempts = 0

    def start(self) -> OperatorSession:
        self._thread = threading.Thread(target=self._open, name="operator-session", daemon=True)
        self._thread.start()
        return self

    def _open(self) -> None:
        from fleet.transport.zenoh_config import tool_config
        from fleet.transport.zenoh_transport import ZenohTransport

        while not self._stop.is_set():
            self.attempts += 1
            config = tool_config(router=self.router, timeout_ms=1000, shared_memory=False, credentials=self._credentials)
            try:
                t = ZenohTransport(config, name=f"console-{self.operator}").start()
            except TransportError as exc:
                if self.attempts == 1:
                    _log.warning("fault console: no session as %s yet (retrying): %s", self.operator, exc)
                self._stop.wait(self._retry_s)
                continue
            with self._lock:
                if self._stop.is_set():
                    t.close()
                    return
                self._transport = t
            return

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._transport is not None

    def publish(self, key: str, payload: bytes) -> None:
        """Publish reliably as the operator.

        Raises:
            TransportError: The session is not open yet, or the publication failed.
        """
        with self._lock:
            t = self._transport
        if t is None:
            raise TransportError(f"the fault console's session as {self.operator} is not connected yet")
        t.publish(key, payload, reliable=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._lock:
            t, self._transport = self._transport, None
        if t is not None:
            t.close()

    def __enter__(self) -> OperatorSession:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
