"""The dashboard's "replay" panel during ``fleet replay --mcap``: play/pause, speed and a mission-time slider.

A viser adapter over :class:`~commands.playback.Playback`, added to the dashboard's own viser server.

Concurrency: viser runs the GUI callbacks on its threads; they only call the playback's thread-safe
controls. A thread of its own (``playback-panel``) moves the slider and the readout with the playback twice
a second; a slider change that is the panel's own is told apart from the operator's by its value.
"""

from __future__ import annotations

import threading
from typing import Any

from commands.playback import Playback

__all__ = ["SPEEDS", "PlaybackPanel"]

SPEEDS = ("1", "5", "10", "20", "50", "100", "200")


class PlaybackPanel:
    """The replay controls in the dashboard's GUI; a context manager."""

    def __init__(self, server: Any, playback: Playback) -> None:
        self._server = server
        self._p = playback
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._handles: list[Any] = []
        self._shown_s = playback.position_s

    def start(self) -> PlaybackPanel:
        g, p = self._server.gui, self._p
        span = max(1.0, p.end_s - p.start_s)
        with g.add_folder("Replay", order=-1.0):  # first in the panel; its readout last, so nothing moves
            self._toggle = g.add_button("Pause")
            speed = f"{p.speed:g}" if f"{p.speed:g}" in SPEEDS else "10"
            self._speed = g.add_dropdown("Speed (x)", SPEEDS, initial_value=speed)
            self._slider = g.add_slider("Mission time (s)", min=p.start_s, max=p.start_s + span,
                                        step=max(1.0, round(span / 500.0)), initial_value=p.position_s)
            self._readout = g.add_markdown(self._text())
        self._handles = [self._readout, self._toggle, self._speed, self._slider]
        self._toggle.on_click(lambda _: self._on_toggle())
        self._speed.on_update(lambda _: self._p.set_speed(float(self._speed.value)))
        self._slider.on_update(lambda _: self._on_slider())
        self._thread = threading.Thread(target=self._run, name="playback-panel", daemon=True)
        self._thread.start()
        return self

    def _text(self) -> str:
        p = self._p
        state = "finished" if p.finished else ("playing" if p.playing else "paused")
        return (f"**{state}** at mission {p.position_s:.0f} s of {p.start_s:.0f}-{p.end_s:.0f} s, "
                f"{p.speed:g}x; {p.published} messages")

    def _on_toggle(self) -> None:
        if self._p.playing:
            self._p.pause()
            self._toggle.label = "Play"
        else:
            self._p.play()
            self._toggle.label = "Pause"

    def _on_slider(self) -> None:
        value = float(self._slider.value)
        if abs(value - self._shown_s) > 1.5 * float(self._slider.step):  # the operator's, not ours
            self._p.seek(value)
            self._shown_s = value

    def _run(self) -> None:
        while not self._stop.wait(0.5):
            try:
                self._shown_s = self._p.position_s
                self._slider.value = self._shown_s
                self._readout.content = self._text()
            except Exception:  # the server is stopping
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for h in self._handles:
            try:
                h.remove()
            except Exception:  # already gone with its server
                pass
        self._handles.clear()

    def __enter__(self) -> PlaybackPanel:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
