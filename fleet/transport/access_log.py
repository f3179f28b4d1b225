"""The router's access-control decisions, read from Zenoh's own log: each denial logged once and counted.

Zenoh 1.10.2 logs access-control decisions only at TRACE (target
``zenoh::net::routing::interceptor::access_control``), every decision, allowed ones included, from Rust
to the process's standard output (measured); the sender of a denied message is told nothing. So the
emulator, which runs the router, turns that log on and reads it through :class:`AccessLog`: file
descriptor 1 becomes a pipe, and one thread reads it line by line:

* an **ingress denial** (a remote tried to publish, subscribe, query, declare a queryable or a token it
  may not) is what an attacker or a misconfigured process does: it is logged once per
  ``(identity, action, key)`` as ``access denied: auv2 may not Put on fleet/x/emulator/faults/set`` and
  counted;
* an **egress denial** is the policy filtering what the router routes to a remote (the recorder is never
  sent raw transmissions): counted, not logged;
* allowed decisions are counted and dropped, and so are the permissions Zenoh works out in advance when
  a key expression is declared (a block of lines after ``caching permissions for``), which are not
  messages;
* a session whose certificate names no identity of the fleet is logged once (everything it sends is
  denied);
* Zenoh's warnings (a refused TLS handshake: no certificate, another authority, plain TCP) are logged,
  time-stamped, each distinct one at most once per :data:`REPEAT_S`;
* every other line (the process's own output) passes through unchanged.

``summary()`` gives the counts (the emulator writes them to ``access.json``). Concurrency: the reader
thread owns the parser state; ``_lock`` guards the counters that :meth:`summary` reads.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Final, Self

__all__ = ["LOG_SPEC", "REPEAT_S", "AccessLog"]

LOG_SPEC: Final = "warn,zenoh::net::routing::interceptor::access_control=trace"
"""Zenoh's log levels while an :class:`AccessLog` reads it (``RUST_LOG`` overrides)."""
REPEAT_S: Final = 10.0
"""A repeated Zenoh warning is logged at most once per this many wall seconds (with its count)."""

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_RUST = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+Z\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(.*)$")
_TARGET = re.compile(r"(?:^|\s)([A-Za-z_][\w]*(?:::\w+)*): (.*)$")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_DECISION = re.compile(
    r"^(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is (?P<verdict>authorized|unauthorized)"
    r" to (?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)$"
)
_CACHING = re.compile(r"caching permissions for `([^`]*)`")
_NO_SUBJECT = re.compile(r"^(?P<zid>[0-9a-f]+) did not match any configured ACL subject")
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_ACL_TARGET: Final = "zenoh::net::routing::interceptor::access_control"
_MISLEADING_HINT: Final = " Hint: increase the system open file limit."  # ends every refused TLS handshake
_CACHE_BLOCK: Final = 9  # Zenoh works out one permission per kind of message when a key expression is declared
_F_SETPIPE_SZ: Final = 1031  # Linux fcntl
_PIPE_BYTES: Final = 1 << 20
_ALLOWED: Final = " is authorized to "


class AccessLog:
    """Reads Zenoh's log from this process's standard output (see the module docstring); a context manager.

    Args:
        stamp: The time stamp put in front of each line this writes (the process's log format).
    """

    def __init__(self, stamp: Callable[[], str] | None = None) -> None:
        self._stamp = stamp or (lambda: time.strftime("%Y-%m-%dT%H:%M:%S"))
        self._lock = threading.Lock()  # guards the counters below
        self.denied: Counter[tuple[str, str, str]] = Counter()
        self.filtered: Counter[tuple[str, str, str]] = Counter()
        self.allowed = 0
        self.unknown_sessions: set[str] = set()
        # reader thread only
        self._cn: dict[str, str] = {}
        self._cache: dict[str, tuple[str, int]] = {}
        self._warned: dict[str, tuple[float, int]] = {}
        self._out: Any = None
        self._stdout: Any = None
        self._saved_fd: int | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------------------- lifecycle

    def start(self) -> Self:
        """Redirect file descriptor 1 (Zenoh's log) through the reader and turn the log on (before any session
        opens). Python's own ``sys.stdout`` keeps writing where it did, directly."""
        import zenoh

        sys.stdout.flush()
        self._saved_fd = os.dup(1)
        self._out = os.fdopen(os.dup(self._saved_fd), "w", buffering=1, errors="replace")
        self._stdout = sys.stdout
        sys.stdout = os.fdopen(os.dup(self._saved_fd), "w", buffering=1, errors="replace")
        read_fd, write_fd = os.pipe()
        with contextlib.suppress(OSError, AttributeError):  # room for bursts: Zenoh's threads block on a full pipe
            fcntl.fcntl(write_fd, _F_SETPIPE_SZ, _PIPE_BYTES)
        os.dup2(write_fd, 1)
        os.close(write_fd)
        self._thread = threading.Thread(target=self._read, args=(read_fd,), name="access-log", daemon=True)
        self._thread.start()
        zenoh.init_log_from_env_or(LOG_SPEC)
        return self

    def close(self) -> None:
        """Give standard output back and read what is left (idempotent)."""
        if self._saved_fd is None:
            return
        sys.stdout.flush()
        os.dup2(self._saved_fd, 1)  # the pipe's last writer is gone: the reader sees its end
        os.close(self._saved_fd)
        self._saved_fd = None
        if self._stdout is not None:
            replaced, sys.stdout, self._stdout = sys.stdout, self._stdout, None
            replaced.close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._out is not None:
            self._out.flush()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _read(self, fd: int) -> None:
        with os.fdopen(fd, "r", errors="replace") as pipe:
            for raw in pipe:
                out = self.feed(raw.rstrip("\n"))
                if out is not None:
                    self._out.write(out + "\n")

    # ------------------------------------------------------------------------------- parsing

    def feed(self, raw: str) -> str | None:
        """One line of standard output; the line to write for it (None: nothing)."""
        line = _ANSI.sub("", raw)
        m = _RUST.match(line)
        if m is None:
            return raw  # the process's own output
        level, rest = m.group(1), m.group(2)
        t = _TARGET.search(rest)
        target, message = (t.group(1), t.group(2)) if t else ("zenoh", rest)
        thread = _THREAD.search(rest[: t.start()] if t else rest)
        thread_id = thread.group(1) if thread else ""
        if target == _ACL_TARGET:
            if _ALLOWED in message:  # the common case: counted; parsed only to learn who a session is
                if "CertCommonName(" in message:
                    self._learn(message)
                with self._lock:
                    self.allowed += 1
                return None
            return self._decision(thread_id, message)
        if level in ("WARN", "ERROR"):
            return self._warning(level, target, message)
        return None

    def _decision(self, thread: str, message: str) -> str | None:
        cached = _CACHING.search(message)
        if cached:
            self._cache[thread] = (cached.group(1), _CACHE_BLOCK)
            return None
        nobody = _NO_SUBJECT.match(message)
        if nobody:
            zid = nobody.group("zid")
            with self._lock:
                first = zid not in self.unknown_sessions
                self.unknown_sessions.add(zid)
            return f"{self._stamp()} access: session {zid[:8]} has no identity of this fleet: all it sends is denied" if first else None
        d = _DECISION.match(message)
        if d is None:
            return None
        if not message.startswith("Using cached result") and thread in self._cache:
            key, left = self._cache[thread]
            if d.group("key") == key and left > 0:  # worked out in advance, not a message
                self._cache[thread] = (key, left - 1)
                return None
            del self._cache[thread]
        return self._count(d)

    def _learn(self, message: str) -> None:
        d, cn = _DECISION.match(message), _CN.search(message)
        if d is not None and cn is not None:
            self._cn[d.group("zid")] = cn.group(1)

    def _count(self, d: re.Match[str]) -> str | None:
        zid = d.group("zid")
        cn = _CN.search(d.group("subject") or "")
        if cn:
            self._cn[zid] = cn.group(1)
        who = self._cn.get(zid) or f"session {zid[:8]}"
        what = (who, d.group("action"), d.group("key"))
        with self._lock:
            if d.group("verdict") == "authorized":
                self.allowed += 1
                return None
            if d.group("flow") == "egress":
                self.filtered[what] += 1
                return None
            self.denied[what] += 1
            first = self.denied[what] == 1
        if not first:
            return None
        return f"{self._stamp()} access denied: {who} may not {d.group('action')} on {d.group('key')}"

    def _warning(self, level: str, target: str, message: str) -> str | None:
        message = message.replace(_MISLEADING_HINT, "").rstrip()
        shape = re.sub(r"\d+", "#", message)
        now = time.monotonic()
        last, repeats = self._warned.get(shape, (-float("inf"), 0))
        if now - last < REPEAT_S:
            self._warned[shape] = (last, repeats + 1)
            return None
        self._warned[shape] = (now, 0)
        more = f" ({repeats} more like it in {REPEAT_S:g} s)" if repeats else ""
        return f"{self._stamp()} zenoh {level} {target}: {message}{more}"

    # ------------------------------------------------------------------------------- results

    def summary(self) -> dict[str, Any]:
        """``denied`` (ingress, by ``"who: action on key"``), ``filtered`` (egress), ``allowed`` and
        ``unknown_sessions`` counts."""
        with self._lock:
            return {
                "denied": {f"{w}: {a} on {k}": n for (w, a, k), n in sorted(self.denied.items())},
                "denied_total": sum(self.denied.values()),
                "filtered": {f"{w}: {a} on {k}": n for (w, a, k), n in sorted(self.filtered.items())},
                "allowed": self.allowed,
                "unknown_sessions": len(self.unknown_sessions),
            }
