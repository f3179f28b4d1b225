"""The operator's login in front of the dashboard: only a logged-in operator reaches viser (and its fault console).

viser serves its page and its websocket on one port, to anyone. Bound to loopback the dashboard may stay
open (who reaches loopback is on the shore computer already, with its credentials). Bound to any other
address, viser listens on loopback only and :class:`OperatorGate` listens where asked, in front of it:

* a request with the operator's **session cookie** is passed through to viser, and the rest of that
  connection with it (page, assets, the websocket that carries the fault console);
* ``GET /?token=SECRET`` or ``POST /login`` with the secret (the token printed at start, or the password
  ``runtime.dashboard_password``) sets that cookie (``HttpOnly``, ``SameSite=Strict``; ``Secure`` over
  HTTPS) and redirects to the page without the secret in its address;
* anything else gets ``401`` and a login form; a websocket upgrade never gets a login form, only ``401``,
  and one whose ``Origin`` is not the gate's own host gets ``403`` (another site cannot drive the console
  through an operator's browser);
* a wrong secret costs the asker :data:`WRONG_SECRET_DELAY_S` before the answer.

With a certificate (``runtime.dashboard_certificate`` and ``..._private_key``) the gate speaks HTTPS.
The fault console then acts as the operator's identity (:mod:`shoreside.operator_session`).

:class:`LoginCheck` is the decision, without sockets; :class:`OperatorGate` the server: an asyncio loop on
a thread of its own. Concurrency: ``LoginCheck``'s ``_lock`` guards its sessions and counters, read from
the gate's loop and from :meth:`OperatorGate.stats`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import html
import ipaddress
import secrets
import ssl
import threading
import urllib.parse
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

__all__ = ["COOKIE", "WRONG_SECRET_DELAY_S", "GateSettings", "LoginCheck", "OperatorGate", "Request",
           "requires_login"]

COOKIE: Final = "fleet_operator"
WRONG_SECRET_DELAY_S: Final = 1.0
_MAX_HEAD: Final = 16 * 1024
_MAX_BODY: Final = 4 * 1024
_HEAD_TIMEOUT_S: Final = 10.0


def requires_login(host: str) -> bool:
    """Whether a dashboard bound to ``host`` needs the operator's login (any address but loopback)."""
    if host in ("localhost", "ip6-localhost"):
        return False
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return True  # a host name that may resolve anywhere


@dataclass(frozen=True, kw_only=True)
class Request:
    """The head of one HTTP request (header names lower case)."""

    method: str
    target: str
    headers: dict[str, str]

    @property
    def path(self) -> str:
        return urllib.parse.urlsplit(self.target).path or "/"

    @property
    def query(self) -> dict[str, str]:
        return dict(urllib.parse.parse_qsl(urllib.parse.urlsplit(self.target).query))

    @property
    def is_websocket(self) -> bool:
        return self.headers.get("upgrade", "").lower() == "websocket"

    def cookie(self, name: str) -> str | None:
        for part in self.headers.get("cookie", "").split(";"):
            k, _, v = part.strip().partition("=")
            if k == name:
                return v
        return None

    @classmethod
    def parse(cls, head: bytes) -> Request | None:
        """The request of ``head`` (up to the blank line), or None when it is not HTTP/1.x."""
        try:
            lines = head.decode("latin-1").split("\r\n")
            method, target, version = lines[0].split(" ")
        except (UnicodeDecodeError, ValueError):
            return None
        if not version.startswith("HTTP/1.") or not target.startswith("/") or not method.isalpha() or not method.isascii():
            return None
        headers: dict[str, str] = {}
        for line in lines[1:]:
            if not line:
                continue
            k, sep, v = line.partition(":")
            if not sep:
                return None
            headers[k.strip().lower()] = v.strip()
        return cls(method=method, target=target, headers=headers)


Verdict = Literal["pass", "login", "set_cookie", "wrong_secret", "forbidden"]


class LoginCheck:
    """Who may pass: the secret, the sessions it opened, and the counts (see the module docstring).

    Args:
        secret: The token or password.
        max_sessions: Sessions remembered (the oldest is forgotten first).
    """

    def __init__(self, secret: str, *, max_sessions: int = 64) -> None:
        if len(secret) < 8:
            raise ValueError("the dashboard's secret must be at least 8 characters")
        self._secret = secret.encode()
        self._max = max_sessions
        self._lock = threading.Lock()  # guards _sessions and counts
        self._sessions: OrderedDict[str, None] = OrderedDict()
        self.counts: Counter[str] = Counter()

    def secret_ok(self, candidate: str) -> bool:
        return hmac.compare_digest(candidate.encode(), self._secret)

    def open_session(self) -> str:
        sid = secrets.token_urlsafe(32)
        with self._lock:
            self._sessions[sid] = None
            while len(self._sessions) > self._max:
                self._sessions.popitem(last=False)
        return sid

    def session_ok(self, sid: str | None) -> bool:
        with self._lock:
            return sid is not None and sid in self._sessions

    def decide(self, req: Request, form_secret: str | None = None) -> Verdict:
        """What to do with ``req`` (``form_secret``: the secret a ``POST /login`` carried)."""
        verdict = self._decide(req, form_secret)
        with self._lock:
            self.counts[verdict] += 1
        return verdict

    def _decide(self, req: Request, form_secret: str | None) -> Verdict:
        if req.is_websocket:
            origin = req.headers.get("origin")
            if origin is not None and urllib.parse.urlsplit(origin).netloc != req.headers.get("host"):
                return "forbidden"
            return "pass" if self.session_ok(req.cookie(COOKIE)) else "forbidden"
        if self.session_ok(req.cookie(COOKIE)):
            return "pass"
        offered = form_secret if (req.method == "POST" and req.path == "/login") else req.query.get("token")
        if offered is None:
            return "login"
        return "set_cookie" if self.secret_ok(offered) else "wrong_secret"

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(sorted(self.counts.items()))


@dataclass(frozen=True, kw_only=True)
class GateSettings:
    """Where the gate listens and what it guards.

    Attributes:
        host, port: Where operators reach the dashboard (port 0: any free one).
        upstream_port: viser's port on 127.0.0.1.
        operator: The operator identity the console acts as (shown on the login page).
        certificate, private_key: PEM files to speak HTTPS; None: plain HTTP.
    """

    host: str
    port: int
    upstream_port: int
    operator: str
    certificate: Path | None = None
    private_key: Path | None = None


_LOGIN_PAGE: Final = """<!doctype html><html><head><meta charset="utf-8"><title>fleet dashboard: operator login</title></head>
<body style="font-family: sans-serif; max-width: 32em; margin: 4em auto">
<h1>Fleet dashboard</h1><p>{message}</p>
<form method="post" action="/login"><label>Operator {operator}: token or password
<input name="secret" type="password" autofocus autocomplete="current-password"></label>
<button type="submit">Log in</button></form></body></html>"""


def _response(status: str, body: bytes = b"", headers: tuple[str, ...] = ()) -> bytes:
    base = [f"HTTP/1.1 {status}", f"Content-Length: {len(body)}", "Connection: close", "Cache-Control: no-store",
            "X-Frame-Options: DENY", *headers]
    return ("\r\n".join(base) + "\r\n\r\n").encode() + body


class OperatorGate:
    """The login gate's server (see the module docstring); a context manager.

    Args:
        settings: Where it listens and what it guards.
        check: The login decision (it holds the secret).
    """

    def __init__(self, settings: GateSettings, check: LoginCheck) -> None:
        self.settings = settings
        self.check = check
        self.https = settings.certificate is not None
        self.port = settings.port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.Server | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._failure: BaseException | None = None

    @property
    def url(self) -> str:
        host = f"[{self.settings.host}]" if ":" in self.settings.host else self.settings.host
        return f"{'https' if self.https else 'http'}://{host}:{self.port}"

    def _tls(self) -> ssl.SSLContext | None:
        s = self.settings
        if s.certificate is None:
            return None
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        ctx.load_cert_chain(str(s.certificate), str(s.private_key) if s.private_key is not None else None)
        return ctx

    def start(self) -> OperatorGate:
        """Listen (returns once listening).

        Raises:
            OSError: The address cannot be bound, or the certificate cannot be read.
        """
        tls = self._tls()
        self._thread = threading.Thread(target=self._run, args=(tls,), name="operator-gate", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._failure is not None:
            raise OSError(f"the dashboard's login gate cannot listen on {self.settings.host}:{self.settings.port}: "
                          f"{self._failure}") from self._failure
        return self

    def _run(self, tls: ssl.SSLContext | None) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            self._server = loop.run_until_complete(
                asyncio.start_server(self._handle, self.settings.host, self.settings.port, ssl=tls))
            self.port = int(self._server.sockets[0].getsockname()[1])
        except (OSError, ssl.SSLError) as exc:
            self._failure = exc
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            self._server.close()
            loop.run_until_complete(self._server.wait_closed())
            loop.close()

    def close(self) -> None:
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def __enter__(self) -> OperatorGate:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, int]:
        return self.check.stats()

    # ------------------------------------------------------------------------------- one connection

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), _HEAD_TIMEOUT_S)
            if len(head) > _MAX_HEAD:
                raise ValueError("head too long")
            req = Request.parse(head[:-4])
            if req is None:
                writer.write(_response("400 Bad Request"))
                return
            form = await self._form_secret(req, reader)
            await self._answer(req, head, form, reader, writer)
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError, ValueError, ConnectionError,
                ssl.SSLError):
            with self.check._lock:
                self.check.counts["bad_request"] += 1
        finally:
            with contextlib.suppress(ConnectionError, ssl.SSLError, RuntimeError):
                writer.close()

    async def _form_secret(self, req: Request, reader: asyncio.StreamReader) -> str | None:
        if not (req.method == "POST" and req.path == "/login"):
            return None
        n = int(req.headers.get("content-length", "0") or 0)
        if not 0 <= n <= _MAX_BODY:
            raise ValueError("form too long")
        body = await asyncio.wait_for(reader.readexactly(n), _HEAD_TIMEOUT_S)
        return dict(urllib.parse.parse_qsl(body.decode("utf-8", "replace"))).get("secret", "")

    async def _answer(self, req: Request, head: bytes, form: str | None, reader: asyncio.StreamReader,
                      writer: asyncio.StreamWriter) -> None:
        verdict = self.check.decide(req, form)
        if verdict == "pass":
            await self._proxy(head, reader, writer)
            return
        if verdict == "set_cookie":
            flags = "; Secure" if self.https else ""
            cookie = f"Set-Cookie: {COOKIE}={self.check.open_session()}; Path=/; HttpOnly; SameSite=Strict{flags}"
            writer.write(_response("303 See Other", headers=(cookie, f"Location: {req.path if req.method == 'GET' else '/'}")))
        elif verdict == "forbidden":
            writer.write(_response("401 Unauthorized" if req.cookie(COOKIE) is None else "403 Forbidden"))
        else:
            if verdict == "wrong_secret":
                await asyncio.sleep(WRONG_SECRET_DELAY_S)
            message = "Wrong token or password." if verdict == "wrong_secret" else "The operator's login is needed."
            page = _LOGIN_PAGE.format(message=message, operator=html.escape(self.settings.operator)).encode()
            writer.write(_response("401 Unauthorized", page, ("Content-Type: text/html; charset=utf-8",)))
        await writer.drain()

    async def _proxy(self, head: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.settings.upstream_port)
        up_writer.write(head)

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            try:
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            except (ConnectionError, ssl.SSLError):
                pass
            finally:
                with contextlib.suppress(ConnectionError, ssl.SSLError, RuntimeError, OSError):
                    dst.close()

        await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))
