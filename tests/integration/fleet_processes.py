"""Helpers for tests that run the fleet's processes: free endpoints, credentials, short missions, process bookkeeping.

Every run is mutual TLS (``runtime.security = "mtls"``, the default): :func:`endpoint_sets` gives ``tls/``
endpoints, :func:`make_credentials` a fresh CA and one certificate per identity for processes started
by hand (``fleet up`` makes its own in ``OUT/credentials``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import psutil

from tests.conftest import REPO

if TYPE_CHECKING:
    from fleet.transport.zenoh_transport import ZenohTransport

TWO = REPO / "configs" / "two_vehicles.toml"
ONE = REPO / "configs" / "single_auv.toml"

# A short survey: 60 m x 60 m per vehicle (about 600 s of mission time, a few thousand keyframes in all).
SMALL_TWO = [
    'vehicles.auv1.workspace="50,-60:110,-60:110,-120:50,-120"',
    'vehicles.auv2.workspace="250,-60:310,-60:310,-120:250,-120"',
    "planner.turn_margin_m=15.0",
]
SMALL_ONE = ['vehicles.auv1.workspace="50,-60:110,-60:110,-120:50,-120"', "planner.turn_margin_m=15.0"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def endpoint_sets(fleet_id: str) -> list[str]:
    """Overrides giving a run its own router port, dashboard port and fleet id (parallel runs never clash)."""
    return [
        f'runtime.router_listen="tls/127.0.0.1:{free_port()}"',
        f"runtime.dashboard_port={free_port()}",
        f'runtime.fleet_id="{fleet_id}"',
    ]


def make_credentials(
    folder: Path, vehicles: Sequence[str] = ("auv1", "auv2"), operators: Sequence[str] = ("operator",),
    extra: Sequence[str] = (),
) -> Path:
    """A new fleet CA in ``folder`` with a certificate for every identity (and ``extra`` names); ``folder``."""
    from fleet.certificate_authority import issue_fleet_credentials
    from fleet.identities import fleet_identities

    names = [i.name for i in fleet_identities(vehicles, operators)] + list(extra)
    issue_fleet_credentials(folder, names)
    return folder


def open_client(ep: str, timeout_s: float, credentials: Path, identity: str = "dashboard") -> ZenohTransport:
    """A Zenoh client of the router at ``ep`` joining as ``identity`` from ``credentials`` (retried until the
    router is up and ``fleet up`` has written its credentials, at most ``timeout_s``)."""
    from fleet.credentials import load_credentials
    from fleet.errors import ConfigError
    from fleet.transport.port import TransportError
    from fleet.transport.zenoh_config import tool_config
    from fleet.transport.zenoh_transport import ZenohTransport

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            creds = load_credentials(credentials, identity)
            return ZenohTransport(tool_config(router=ep, timeout_ms=1000, shared_memory=False, credentials=creds),
                                  name="test").start()
        except (TransportError, ConfigError):  # not up yet, or fleet up is still writing its credentials
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def router_of(sets: Sequence[str]) -> str:
    """The router endpoint that :func:`endpoint_sets` chose."""
    return next(s for s in sets if s.startswith("runtime.router_listen")).split("=", 1)[1].strip('"')


def fleet_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "commands.cli", *args]


def with_sets(sets: Sequence[str]) -> list[str]:
    out: list[str] = []
    for s in sets:
        out += ["--set", s]
    return out


def env(**extra: str) -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONUNBUFFERED"] = "1"
    e.update(extra)
    return e


def processes_mentioning(marker: str) -> list[psutil.Process]:
    """Live processes whose command line contains ``marker`` (a run's unique output folder)."""
    found = []
    for p in psutil.process_iter(["cmdline", "status"]):
        try:
            cmd = " ".join(p.info["cmdline"] or [])
            if marker in cmd and p.info["status"] != psutil.STATUS_ZOMBIE and p.pid != os.getpid():
                found.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return found


def wait_for(pred: Callable[[], bool], timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


@contextmanager
def started(argv: list[str], log: Path, **popen: Any) -> Iterator[subprocess.Popen[bytes]]:
    """A process with its output in ``log``; killed (with its group) on exit if still running."""
    with log.open("wb") as f:
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, cwd=REPO, **popen)
        try:
            yield proc
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait(timeout=10)


class Recorder:
    """Thread-safe list of callback payloads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # guards items
        self.items: list[Any] = []

    def add(self, item: Any) -> None:
        with self._lock:
            self.items.append(item)

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self.items)
