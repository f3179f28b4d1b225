"""The dashboard behind the operator's login, served over HTTPS on 127.0.0.1 (a certificate turns the gate on).

Bound to any address but loopback the gate is always on (``requires_login``, unit-tested); the test binds
to loopback only, so it asks for HTTPS, which puts the same gate in front of viser. No router is needed:
the dashboard is a peer that opens at once. Without the token: the page is the login form (401) and the
websocket that carries the fault console is refused (401); a wrong token costs a delay and gets 401; with
the token the operator gets a session cookie and the real page, and the websocket upgrade goes through;
a websocket from another site's page is refused (403). Over plain HTTP to the HTTPS port: nothing.
"""

from __future__ import annotations

import http.client
import socket
import ssl
from collections.abc import Iterator
from typing import Any

import pytest

from fleet.config import load_config
from shoreside.dashboard_access import DashboardAccess
from shoreside.dashboard_process import Dashboard
from shoreside.operator_gate import COOKIE
from tests.conftest import REPO
from tests.integration.fleet_processes import free_port, make_credentials

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Dashboard, ssl.SSLContext]]:
    creds = make_credentials(tmp_path_factory.mktemp("credentials"))
    cfg = load_config(REPO / "configs" / "two_vehicles.toml", [f'runtime.router_listen="tls/127.0.0.1:{free_port()}"'])
    access = DashboardAccess.from_config(cfg, str(creds), certificate=str(creds / "dashboard.pem"),
                                         private_key=str(creds / "dashboard.key"))
    ctx = ssl.create_default_context(cafile=str(creds / "ca.pem"))  # the browser trusts the fleet's CA
    with Dashboard(cfg, host="127.0.0.1", port=free_port(), access=access) as d:
        yield d, ctx


def _get(d: Dashboard, ctx: ssl.SSLContext, target: str, **headers: str) -> http.client.HTTPResponse:
    conn = http.client.HTTPSConnection("127.0.0.1", d.port, context=ctx, timeout=30)
    conn.request("GET", target, headers=headers)
    return conn.getresponse()


def _ws_headers(**extra: str) -> dict[str, str]:
    return {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
            "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Protocol": "viser-v1", **extra}


def test_without_the_token_there_is_only_the_login_form(dashboard: tuple[Dashboard, Any]) -> None:
    d, ctx = dashboard
    assert d.gate is not None and d.url.startswith(f"https://127.0.0.1:{d.port}/?token=")
    page = _get(d, ctx, "/")
    body = page.read().decode()
    assert page.status == 401 and "operator" in body.lower() and "viser" not in body.lower()
    ws = _get(d, ctx, "/", **_ws_headers())
    assert ws.status == 401  # no fault console without the login
    wrong = _get(d, ctx, "/?token=not-the-token")
    assert wrong.status == 401


def test_the_token_logs_the_operator_in_and_the_console_connects(dashboard: tuple[Dashboard, Any]) -> None:
    d, ctx = dashboard
    assert d.access is not None
    login = _get(d, ctx, f"/?token={d.access.secret}")
    assert login.status == 303 and login.getheader("Location") == "/"
    cookie = login.getheader("Set-Cookie") or ""
    assert cookie.startswith(f"{COOKIE}=") and "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Secure" in cookie
    session = cookie.split(";", 1)[0]
    page = _get(d, ctx, "/", Cookie=session)
    assert page.status == 200 and "<html" in page.read().decode().lower()  # viser's page
    ws = _get(d, ctx, "/", Cookie=session, Origin=f"https://127.0.0.1:{d.port}", Host=f"127.0.0.1:{d.port}",
              **_ws_headers())
    assert ws.status == 101  # the websocket that carries the fault console
    forged = _get(d, ctx, "/", Cookie=session, Origin="https://evil.example", **_ws_headers())
    assert forged.status == 403


def test_plain_http_to_the_https_port_gets_nothing(dashboard: tuple[Dashboard, Any]) -> None:
    d, _ = dashboard
    with socket.create_connection(("127.0.0.1", d.port), timeout=10) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        try:
            data = s.recv(4096)
        except (ConnectionError, TimeoutError):
            data = b""
    assert b"viser" not in data.lower() and not data.startswith(b"HTTP/1.1 200")
