"""What every process of the distributed fleet shares: its command line, the mission clock, and stopping.

* **Command line.** Every process takes ``--config FILE``, ``--set key=value`` (repeatable),
  ``--router tls/HOST:PORT`` (default ``runtime.connect_endpoint``), ``--epoch UNIX_S``, ``--out DIR`` and
  ``--credentials DIR``. Environment variables stand in for the options a container sets:
  ``FLEET_CONFIG``, ``FLEET_ROUTER``, ``FLEET_EPOCH``, ``FLEET_OUT``, ``FLEET_CREDENTIALS`` (and
  ``FLEET_VEHICLE`` for the agent).
* **Identity.** With ``runtime.security = "mtls"`` (the default) a process joins as one identity of the
  fleet, its certificate in the credentials folder (:func:`credentials_for`); with ``"none"`` it joins
  unauthenticated and says so (:data:`INSECURE_WARNING`).
* **Mission clock.** Acoustic ranging is one-way travel time with synchronised clocks, so every process of
  a simulated fleet must agree on mission time 0 and the time scale: mission time =
  ``runtime.time_scale`` x (wall time - epoch). The epoch is ``--epoch`` / ``FLEET_EPOCH`` when given (the
  launcher gives every process the same); otherwise the emulator takes its own start time and serves it
  on ``emulator/clock``, and the simulator asks it there.
* **Stopping.** SIGINT and SIGTERM set a :class:`threading.Event` that the process's loop watches; the
  loop then closes everything and writes its results.
* **Time stamps.** Every log record and every line a process prints with :func:`say` starts with the
  wall time (UTC, ms) and the mission time (:data:`TIME_PREFIX`), so the logs of the fleet's processes line
  up; :func:`strip_time_prefix` takes it off a line again.
* **Timing.** :class:`Durations` collects how long a process's recurring work took (wall ms), for its
  results: how close to its deadlines the fleet runs.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Final, Self

from fleet.clock import Clock, ScaledClock
from fleet.config import Config, load_config
from fleet.credentials import CredentialError, Credentials, load_credentials
from fleet.errors import ConfigError, FleetError
from fleet.keys import FleetKeys
from fleet.transport.port import Transport, TransportError
from fleet.wire.codec import MessageDecoder
from fleet.wire.messages import MissionClock

__all__ = [
    "INSECURE_WARNING",
    "TIME_PREFIX",
    "Durations",
    "StopOnSignal",
    "add_common_args",
    "add_credentials_arg",
    "clock_from_epoch",
    "config_from_args",
    "credentials_for",
    "fetch_clock",
    "out_dir",
    "parse_epoch",
    "router_endpoint",
    "say",
    "set_log_clock",
    "setup_logging",
    "strip_time_prefix",
    "time_stamp",
    "wait_until",
]

_log = logging.getLogger(__name__)


def add_common_args(p: argparse.ArgumentParser, *, out_default: str | None = None) -> None:
    """The options every fleet process takes (environment variables as defaults, for containers)."""
    p.add_argument("--config", default=os.environ.get("FLEET_CONFIG"), help="mission TOML file (env FLEET_CONFIG)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    p.add_argument(
        "--router",
        default=os.environ.get("FLEET_ROUTER") or None,
        help="the emulator's router endpoint, tls/HOST:PORT (env FLEET_ROUTER; default runtime.router_connect)",
    )
    add_credentials_arg(p)
    p.add_argument(
        "--epoch",
        default=os.environ.get("FLEET_EPOCH") or None,
        help="wall time (Unix s) of mission time 0, shared by the fleet (env FLEET_EPOCH)",
    )
    p.add_argument(
        "--out", default=os.environ.get("FLEET_OUT") or out_default, help="folder for this process's results"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")


def add_credentials_arg(p: argparse.ArgumentParser) -> None:
    """``--credentials DIR`` (env ``FLEET_CREDENTIALS``): where this process's certificate and key are."""
    p.add_argument(
        "--credentials",
        default=os.environ.get("FLEET_CREDENTIALS") or None,
        help="folder with the fleet CA and this process's certificate and key, from `fleet keys init` "
             "(env FLEET_CREDENTIALS; default runtime.credentials)",
    )


INSECURE_WARNING: Final = (
    'warning: runtime.security = "none": Zenoh links are plain TCP with no identities; anyone who reaches '
    "the router can read the fleet and publish on it (docs/security.md)"
)
_warned_insecure = False


def credentials_for(cfg: Config, folder: str | None, identity: str) -> Credentials | None:
    """The checked credential this process joins as, or None with ``runtime.security = "none"`` (warned once).

    Args:
        cfg: The mission.
        folder: ``--credentials`` (None: ``runtime.credentials``, relative to the config file).
        identity: Who this process is (a vehicle's name, ``emulator``, ``sim``, ``dashboard``, an operator).

    Raises:
        CredentialError: No folder, or the credential in it is missing, expired or not this identity's.
    """
    global _warned_insecure
    if cfg.runtime.security == "none":
        if not _warned_insecure:
            _warned_insecure = True
            say(INSECURE_WARNING)
        return None
    where = folder or (str(cfg.resolve(cfg.runtime.credentials)) if cfg.runtime.credentials else "")
    if not where:
        raise CredentialError(
            f"{identity} needs its credential: give --credentials DIR (or FLEET_CREDENTIALS, or "
            'runtime.credentials) made by `fleet keys init`, or ask for runtime.security = "none"'
        )
    return load_credentials(where, identity)


TIME_PREFIX: Final = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z mission=\S+ ")
"""What :func:`say` and the log records put in front of a line: ``2026-12-22T03:50:01.123Z mission=+12.3s``."""

_log_clock: Clock | None = None  # set once by the process when it knows its mission clock


def set_log_clock(clock: Clock | None) -> None:
    """The mission clock to stamp log lines with (None: ``mission=-`` until the clock is known)."""
    global _log_clock
    _log_clock = clock


def time_stamp() -> str:
    """Wall time (UTC, ms) and mission time, as every line of a process's log starts."""
    wall = time.time()
    text = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(wall)) + f".{int(wall * 1000) % 1000:03d}Z"
    clock = _log_clock
    mission = f"{clock.now_s():+.1f}s" if clock is not None else "-"
    return f"{text} mission={mission}"


def strip_time_prefix(line: str) -> str:
    """``line`` without its :func:`time_stamp` (unchanged when it has none)."""
    return TIME_PREFIX.sub("", line, count=1)


def say(message: str) -> None:
    """Print one line of a process's output, time-stamped like its log records."""
    print(f"{time_stamp()} {message}", flush=True)


class _Stamped(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"{time_stamp()} {super().format(record)}"


def setup_logging(verbose: bool) -> None:
    """Log to stderr, time-stamped; at INFO when ``verbose`` (a later call may raise the level, never lower it)."""
    root = logging.getLogger()
    if not any(isinstance(h.formatter, _Stamped) for h in root.handlers):
        handler = logging.StreamHandler()
        handler.setFormatter(_Stamped("%(levelname)s %(name)s: %(message)s"))
        root.addHandler(handler)
        root.setLevel(logging.WARNING)
    if verbose:
        root.setLevel(logging.INFO)


def config_from_args(args: argparse.Namespace) -> Config:
    """The mission config of ``--config`` with ``--set`` overrides.

    Raises:
        ConfigError: No config given, or it is invalid.
    """
    if not args.config:
        raise ConfigError("no mission config: give --config FILE (or set FLEET_CONFIG)")
    return load_config(args.config, list(args.set or []))


def router_endpoint(cfg: Config, override: str | None) -> str:
    """The router endpoint to connect to: ``--router`` when given, else the config's.

    Raises:
        ConfigError: Not an endpoint, or its scheme does not match ``runtime.security`` (``tls/`` with
            ``mtls``, which is refused otherwise only by a silent retry).
    """
    ep = override or cfg.runtime.connect_endpoint
    scheme = "tls" if cfg.runtime.security == "mtls" else "tcp"
    if not ep.startswith(("tcp/", "udp/", "tls/", "quic/")) or ":" not in ep:
        raise ConfigError(f"--router must look like {scheme}/HOST:PORT, got {ep!r}")
    if (scheme == "tls") != ep.startswith("tls/"):
        raise ConfigError(f'--router {ep!r} must be {scheme}/HOST:PORT with runtime.security = "{cfg.runtime.security}"')
    return ep


def parse_epoch(text: str | None) -> float | None:
    """``--epoch`` as a float (Unix s), or None when not given.

    Raises:
        ConfigError: Not a finite number.
    """
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except ValueError as exc:
        raise ConfigError(f"--epoch must be a Unix time in seconds, got {text!r}") from exc
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"--epoch must be a Unix time in seconds, got {text!r}")
    return value


def clock_from_epoch(cfg: Config, epoch_wall_s: float | None) -> ScaledClock:
    """The mission clock at the config's time scale; epoch now when None. It stamps the process's log."""
    clock = ScaledClock(cfg.runtime.time_scale, epoch_wall_s)
    set_log_clock(clock)
    return clock


def fetch_clock(
    transport: Transport, keys: FleetKeys, stop: threading.Event, *, retry_s: float = 0.5
) -> ScaledClock | None:
    """Ask the emulator for the mission clock until it answers (it then stamps the process's log); None if
    ``stop`` is set first."""
    decoder = MessageDecoder("mission clock", strict=False)
    while not stop.is_set():
        try:
            replies = transport.get(keys.clock, timeout_s=1.0)
        except TransportError as exc:
            _log.info("mission clock not available yet: %s", exc)
            replies = []
        for _key, payload in replies:
            msg = decoder.decode(payload, MissionClock)
            if msg is not None and msg.time_scale > 0:
                clock = ScaledClock(msg.time_scale, msg.epoch_wall_s)
                set_log_clock(clock)
                return clock
        stop.wait(retry_s)
    return None


class StopOnSignal:
    """A context manager: SIGINT and SIGTERM set :attr:`event` (and restore the old handlers on exit).

    Install it from the main thread only (Python delivers signals there).
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.event = threading.Event()
        self.received: int | None = None
        self._signals = tuple(signals)
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.received = signum
        self.event.set()

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            for s in self._signals:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)  # type: ignore[arg-type]
        self._old.clear()


def out_dir(text: str | None) -> Path | None:
    """``--out`` as a created folder, or None."""
    if not text:
        return None
    p = Path(text)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FleetError(f"cannot create the output folder {text!r}: {exc.strerror}") from exc
    return p


def wait_until(
    pred: Callable[[], bool], timeout_s: float, stop: threading.Event | None = None, step_s: float = 0.05
) -> bool:
    """Poll ``pred()`` until it holds or ``timeout_s`` (wall) passes; False on timeout or stop."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        if stop is not None and stop.wait(step_s):
            return False
        if stop is None:
            time.sleep(step_s)
    return bool(pred())


class Durations:
    """Wall durations of recurring work, by name: count, mean, max and percentiles, in ms.

    Not thread-safe: one owner thread records and summarises. At most ``max_samples`` samples per name are
    kept for the percentiles (the oldest go first); count, mean and max cover every sample.
    """

    def __init__(self, max_samples: int = 200_000) -> None:
        self._max_samples = max_samples
        self._samples: dict[str, collections.deque[float]] = {}
        self._count: dict[str, int] = {}
        self._sum: dict[str, float] = {}
        self._max: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        """Record one duration of ``name`` (s)."""
        ms = 1000.0 * seconds
        box = self._samples.get(name)
        if box is None:
            box = self._samples[name] = collections.deque(maxlen=self._max_samples)
            self._count[name], self._sum[name], self._max[name] = 0, 0.0, 0.0
        box.append(ms)
        self._count[name] += 1
        self._sum[name] += ms
        self._max[name] = max(self._max[name], ms)

    def summary(self, *, percentiles: Sequence[float] = (50.0, 95.0, 99.0)) -> dict[str, dict[str, float]]:
        """Per name: ``count``, ``mean``, ``max`` and ``p50``... (ms), names sorted."""
        out: dict[str, dict[str, float]] = {}
        for name in sorted(self._samples):
            n = self._count[name]
            row: dict[str, float] = {"count": n, "mean": self._sum[name] / n, "max": self._max[name]}
            ordered = sorted(self._samples[name])
            for q in percentiles:
                row[f"p{q:g}"] = ordered[min(len(ordered) - 1, math.ceil(q / 100.0 * len(ordered)) - 1)]
            out[name] = row
        return out
