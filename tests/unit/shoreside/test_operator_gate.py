"""The operator's login, decided without sockets: who passes to the dashboard, who gets the login form."""

from __future__ import annotations

import pytest

from shoreside.operator_gate import COOKIE, LoginCheck, Request, requires_login

SECRET = "s3cret-token-123"


def req(target: str = "/", method: str = "GET", **headers: str) -> Request:
    head = f"{method} {target} HTTP/1.1\r\nHost: 10.0.0.1:8080\r\n" + "".join(
        f"{k.replace('_', '-')}: {v}\r\n" for k, v in headers.items())
    parsed = Request.parse(head.encode())
    assert parsed is not None
    return parsed


@pytest.mark.parametrize(("host", "needed"), [
    ("127.0.0.1", False), ("127.0.0.2", False), ("::1", False), ("localhost", False),
    ("0.0.0.0", True), ("10.0.0.1", True), ("::", True), ("topside.local", True),
])
def test_only_loopback_may_stay_open(host: str, needed: bool) -> None:
    assert requires_login(host) is needed


def test_without_the_credential_nobody_passes() -> None:
    check = LoginCheck(SECRET)
    assert check.decide(req("/")) == "login"
    assert check.decide(req("/assets/app.js")) == "login"
    assert check.decide(req("/", Upgrade="websocket", Connection="Upgrade")) == "forbidden"  # the fault console
    assert check.decide(req("/", Cookie=f"{COOKIE}=made-up")) == "login"
    assert check.decide(req("/?token=wrong")) == "wrong_secret"
    assert check.decide(req("/login", "POST"), form_secret="wrong") == "wrong_secret"


def test_the_token_or_password_opens_a_session_that_passes() -> None:
    check = LoginCheck(SECRET)
    assert check.decide(req(f"/?token={SECRET}")) == "set_cookie"
    assert check.decide(req("/login", "POST"), form_secret=SECRET) == "set_cookie"
    sid = check.open_session()
    assert check.decide(req("/", Cookie=f"other=1; {COOKIE}={sid}")) == "pass"
    assert check.decide(req("/", Upgrade="websocket", Cookie=f"{COOKIE}={sid}", Origin="http://10.0.0.1:8080")) == "pass"


def test_another_site_cannot_drive_the_console_through_an_operators_browser() -> None:
    check = LoginCheck(SECRET)
    sid = check.open_session()
    ws = req("/", Upgrade="websocket", Cookie=f"{COOKIE}={sid}", Origin="https://evil.example")
    assert check.decide(ws) == "forbidden"


def test_sessions_are_bounded_and_counted() -> None:
    check = LoginCheck(SECRET, max_sessions=2)
    first = check.open_session()
    check.open_session()
    check.open_session()
    assert not check.session_ok(first)
    check.decide(req("/"))
    assert check.stats() == {"login": 1}


@pytest.mark.parametrize("head", [b"", b"GET\r\n", b"GET / SPDY/3\r\n", b"GET http://x/ HTTP/1.1\r\n",
                                  b"GET / HTTP/1.1\r\nno colon\r\n", b"\xff\xfe / HTTP/1.1"])
def test_garbage_is_not_a_request(head: bytes) -> None:
    assert Request.parse(head) is None


def test_a_short_secret_is_refused() -> None:
    with pytest.raises(ValueError):
        LoginCheck("short")
