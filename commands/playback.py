"""``fleet replay --mcap FILE``: a recorded mission played back into the project's dashboard.

The recording (:mod:`fleet.recording`) carries every message the fleet's bus carried, on its own key; a
:class:`Playback` publishes them again, on the same keys, onto an in-memory bus that a
:class:`~shoreside.dashboard_process.Dashboard` listens to, at ``speed`` mission seconds per wall second
(the dashboard then looks as it did live, at that time scale). The dashboard gets a "replay" panel:
play/pause, the speed, and a slider to seek to any mission time. Seeking forward publishes everything up to
there at once (the dashboard keeps the newest map, pose graph and plan of each vehicle, as it does when a
browser joins late); seeking back starts the dashboard's state again from the recording's start and does
the same. The mission config comes from the recording (its ``mission.toml`` and the overrides it was run
with), unless ``--config`` names another.

Concurrency: one playback thread publishes (the in-memory bus hands each message to the dashboard's feed
queue on it); GUI callbacks only set the wanted position, speed and pause under ``_lock`` and wake it.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fleet.config import Config, load_config
from fleet.errors import ConfigError, InputError
from fleet.recording import RecordingError, RecordingReader
from fleet.transport.port import Transport
from fleet.wire.codec import encode
from fleet.wire.messages import Message

__all__ = ["Playback", "ReplaySession", "add_arguments", "recording_config", "run"]


class Playback:
    """Plays a recording onto a transport (see the module docstring); a context manager.

    Args:
        reader: The recording.
        transport: Where to publish (the dashboard's bus; not closed here).
        speed: Mission seconds per wall second.
        reset: Called (on the playback thread) before a seek backwards, to start the receiver's state again.
        pace: Called with the mission seconds per wall second the receiver should carry its clock on at
            (the speed; 0 while paused), whenever that changes.
    """

    def __init__(self, reader: RecordingReader, transport: Transport, *, speed: float = 10.0,
                 reset: Callable[[], None] | None = None, pace: Callable[[float], None] | None = None) -> None:
        if not speed > 0:
            raise ConfigError(f"--speed must be > 0, got {speed}")
        self.reader = reader
        self._transport = transport
        self._reset = reset
        self._pace = pace
        self._lock = threading.Lock()  # guards _speed, _playing, _seek_to
        self._speed = speed
        self._playing = True
        self._seek_to: float | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._messages = list(reader.messages())  # decoded once: (log time ns, key, message)
        self.index = 0  # next message to publish (playback thread)
        self.published = 0
        t0, t1 = (self._messages[0][0], self._messages[-1][0]) if self._messages else (0, 0)
        self.start_s, self.end_s = reader.mission_t_s(t0), reader.mission_t_s(t1)
        self.position_s = self.start_s

    # ----------------------------------------------------------------------------- control (any thread)

    def play(self) -> None:
        with self._lock:
            self._playing = True
        self._paced()
        self._wake.set()

    def pause(self) -> None:
        with self._lock:
            self._playing = False
        self._paced()
        self._wake.set()

    def _paced(self) -> None:
        if self._pace is not None:
            with self._lock:
                rate = self._speed if self._playing else 0.0
            self._pace(rate)

    @property
    def playing(self) -> bool:
        with self._lock:
            return self._playing

    def set_speed(self, speed: float) -> None:
        if speed > 0:
            with self._lock:
                self._speed = speed
            self._paced()
            self._wake.set()

    @property
    def speed(self) -> float:
        with self._lock:
            return self._speed

    def seek(self, mission_t_s: float) -> None:
        """Go to mission time ``mission_t_s`` (clamped to the recording)."""
        with self._lock:
            self._seek_to = min(max(mission_t_s, self.start_s), self.end_s)
        self._wake.set()

    @property
    def finished(self) -> bool:
        return self.index >= len(self._messages)

    # ----------------------------------------------------------------------------- lifecycle

    def start(self) -> Playback:
        self._thread = threading.Thread(target=self._run, name="playback", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def __enter__(self) -> Playback:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------------- the playback thread

    def _publish(self, key: str, msg: Message) -> None:
        self._transport.publish(key, encode(msg), reliable=True)
        self.published += 1

    def _jump(self, target_s: float) -> None:
        """Publish everything up to ``target_s`` at once (from the start again when going back)."""
        if target_s < self.position_s and self._reset is not None:
            self._reset()
            self.index = 0
        while self.index < len(self._messages):
            t, key, msg = self._messages[self.index]
            if self.reader.mission_t_s(t) > target_s:
                break
            self._publish(key, msg)
            self.index += 1
        self.position_s = target_s

    def _run(self) -> None:
        anchor_wall, anchor_s = time.monotonic(), self.position_s
        while not self._stop.is_set():
            with self._lock:
                seek, self._seek_to = self._seek_to, None
                playing, speed = self._playing, self._speed
            if seek is not None:
                self._jump(seek)
                anchor_wall, anchor_s = time.monotonic(), self.position_s
            if not playing or self.finished:
                self._wake.wait(0.2)
                self._wake.clear()
                anchor_wall, anchor_s = time.monotonic(), self.position_s
                continue
            t, key, msg = self._messages[self.index]
            due_s = self.reader.mission_t_s(t)
            wait = (due_s - anchor_s) / speed - (time.monotonic() - anchor_wall)
            if wait > 0:
                if self._wake.wait(min(wait, 0.2)):
                    self._wake.clear()
                    anchor_wall, anchor_s = time.monotonic(), self._now(anchor_wall, anchor_s, speed)
                continue
            self._publish(key, msg)
            self.index += 1
            self.position_s = max(self.position_s, due_s)

    def _now(self, anchor_wall: float, anchor_s: float, speed: float) -> float:
        return min(self.end_s, anchor_s + (time.monotonic() - anchor_wall) * speed)


# ----------------------------------------------------------------------------------------- the command


def recording_config(reader: RecordingReader, config: str | None, overrides: Sequence[str]) -> Config:
    """The mission config of a recording: ``config`` if given, else the one it carries (with its overrides).

    Raises:
        InputError: The recording carries no config and none was given.
    """
    if config is not None:
        return load_config(config, list(overrides))
    text, recorded = reader.config_text, reader.overrides
    if text is None:
        raise InputError(f"{reader.path} carries no mission config: give --config FILE")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mission.toml"
        p.write_text(text)
        return load_config(p, [*recorded, *overrides])


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``fleet replay``'s options for a recording (the alog ones are beside them)."""
    p.add_argument("--mcap", help="play a recorded mission (fleet record) back into the dashboard")
    p.add_argument("--speed", type=float, default=10.0, help="mission seconds per wall second (default 10)")
    p.add_argument("--start", type=float, help="mission time to start at, s (default: the recording's start)")
    p.add_argument("--config", help="the mission config (default: the one the recording carries)")
    p.add_argument("--host", help="address to serve the dashboard on (default [runtime].dashboard_host)")
    p.add_argument("--port", type=int, help="port to serve the dashboard on (default [runtime].dashboard_port)")
    p.add_argument("--exit-at-end", action="store_true", help="stop once the whole recording has been played")


def run(args: argparse.Namespace) -> int:
    """Serve the dashboard and play the recording into it until interrupted (or its end, ``--exit-at-end``)."""
    try:
        reader = RecordingReader.open(args.mcap)
    except RecordingError as exc:
        raise InputError(str(exc)) from exc
    for note in reader.notes:
        print(f"replay: {note}", flush=True)
    if len(reader) == 0:
        raise InputError(f"{args.mcap} holds no fleet message to play")
    cfg = recording_config(reader, args.config, args.set or [])
    session = ReplaySession(cfg, reader, speed=args.speed, host=args.host, port=args.port)
    with session:
        print(f"dashboard: {session.url}", flush=True)
        p = session.playback
        print(f"replay: {len(reader)} messages, mission {p.start_s:.0f}-{p.end_s:.0f} s, at {p.speed:g}x", flush=True)
        if args.start is not None:
            p.seek(args.start)
        return session.wait(exit_at_end=args.exit_at_end)


class ReplaySession:
    """The dashboard, its in-memory bus and the playback, together; a context manager."""

    def __init__(self, cfg: Config, reader: RecordingReader, *, speed: float, host: str | None,
                 port: int | None) -> None:
        import dataclasses

        from fleet.transport.memory import InMemoryBus

        # The dashboard extrapolates mission time between messages at the time scale: the replay's speed.
        self.cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, time_scale=speed))
        self.reader = reader
        self.bus = InMemoryBus()
        self._host, self._port = host, port
        self.dashboard: Any = None
        self.playback = Playback(reader, self.bus.transport("playback"), speed=speed, reset=self._restart_dashboard,
                                 pace=self._pace)
        self._controls: Any = None

    def _open_dashboard(self) -> None:
        from shoreside.dashboard_access import DashboardAccess
        from shoreside.dashboard_process import Dashboard

        self.dashboard = Dashboard(self.cfg, host=self._host, port=self._port,
                                   transport=self.bus.transport(f"dashboard-{time.monotonic_ns()}"),
                                   catch_up=False, access=DashboardAccess.on_local_bus(self.cfg)).start()
        self._port = self.dashboard.port
        from commands.playback_panel import PlaybackPanel

        self._controls = PlaybackPanel(self.dashboard.app.server, self.playback).start()

    def _pace(self, rate: float) -> None:
        """The dashboard carries its mission clock on between messages at the replay's pace (0: paused)."""
        app = self.dashboard.app if self.dashboard is not None else None
        if app is not None:
            app.state.time_scale = rate  # a float the render thread reads each pass

    def _restart_dashboard(self) -> None:
        """A fresh dashboard on the same port (the browser reconnects): the state from the start again."""
        old = self.dashboard
        if self._controls is not None:
            self._controls.close()
        if old is not None:
            old.close()
        self._open_dashboard()
        self._pace(self.playback.speed if self.playback.playing else 0.0)

    @property
    def url(self) -> str:
        return str(self.dashboard.url)

    def __enter__(self) -> ReplaySession:
        self._open_dashboard()
        self.playback.start()
        self._pace(self.playback.speed)
        return self

    def __exit__(self, *exc: object) -> None:
        self.playback.close()
        if self._controls is not None:
            self._controls.close()
        if self.dashboard is not None:
            self.dashboard.close()

    def wait(self, *, exit_at_end: bool) -> int:
        from fleet import process_kit

        with process_kit.StopOnSignal() as sig:
            while not sig.event.wait(0.5):
                if exit_at_end and self.playback.finished:
                    time.sleep(1.0)  # let the dashboard draw the last of it
                    print(f"replay: played {self.playback.published} messages", flush=True)
                    return 0
                app = self.dashboard.app
                if app is not None and app.failure is not None:
                    print(f"error: the dashboard's render thread failed: {app.failure}", flush=True)
                    return 1
        return 130
