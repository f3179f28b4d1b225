"""The fault console: its GUI folder, the fault commands it sends, and the clears of timed scenarios.

Concurrency: its buttons' callbacks run on viser's threads; they only publish the command (reliable) and
push it onto ``_requests`` (a ``queue.SimpleQueue``). The render thread calls :meth:`FaultConsole.drain`,
:meth:`FaultConsole.on_answer` and :meth:`FaultConsole.send_due_clears`; nothing else is shared.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Callable, Sequence
from typing import Any

from fleet.wire.messages import FaultCommand, FaultsApplied
from shoreside.scenarios import LOSS_MODELS, clear_command, link_choices, parse_link, scenarios, set_command
from shoreside.state import FleetState
from shoreside.ui.panels import HtmlPanel

__all__ = ["FaultConsole"]

_log = logging.getLogger(__name__)


class FaultConsole:
    """The operator's controls over the emulated channel.

    Args:
        publish: Sends a fault command to the emulator (reliable).
        wake: Wakes the render thread (to log a request at once).
    """

    applied: HtmlPanel
    """What the emulator applies, at the top of the folder (set by :meth:`build`)."""

    def __init__(self, publish: Callable[[FaultCommand], None], wake: Callable[[], None]) -> None:
        self._publish = publish
        self._wake = wake
        self._requests: queue.SimpleQueue[tuple[FaultCommand, float | None]] = queue.SimpleQueue()
        self._timed: dict[str, float] = {}  # request id -> duration, until the emulator applies it
        self._clear_at_s: list[float] = []

    # ------------------------------------------------------------------------------------ GUI

    def build(self, gui: Any, vehicles: Sequence[str]) -> None:
        """Add the *Fault console* folder: what the emulator applies, the controls, the scenarios."""
        g = gui
        with g.add_folder("Fault console"):
            self.applied = HtmlPanel(g.add_html("<div>applied: (no answer from the emulator yet)</div>"))
            self._scope = g.add_dropdown("scope", link_choices(tuple(vehicles)), initial_value="all links")
            self._loss_model = g.add_dropdown("loss model", LOSS_MODELS, initial_value="bernoulli")
            self._loss_p = g.add_slider("loss probability", min=0.0, max=1.0, step=0.05, initial_value=0.5)
            self._burst = g.add_number("burst (packets)", initial_value=4.0, min=1.0, max=100.0, step=0.5)
            self._rate = g.add_dropdown("modem rate", ("keep", "0", "1", "2", "3", "4", "5"), initial_value="keep")
            self._blackout = g.add_dropdown("blackout", ("keep", "on", "off"), initial_value="keep")
            self._range = g.add_number("range limit (m, 0 keeps)", initial_value=0.0, min=0.0, max=100000.0, step=10.0)
            apply = g.add_button("Apply to scope")
            apply.on_click(lambda _: self._apply())
            clear = g.add_button("Clear scope")
            clear.on_click(lambda _: self.send(clear_command(parse_link(self._scope.value))))
            g.add_markdown("**Scenarios**")
            for sc in scenarios(tuple(vehicles)):
                b = g.add_button(sc.name)
                b.on_click(lambda _, sc=sc: self.send_all(sc.commands(), sc.duration_s))

    def _apply(self) -> None:
        try:
            rate = None if self._rate.value == "keep" else int(self._rate.value)
            blackout = {"keep": None, "on": True, "off": False}[self._blackout.value]
            rng = float(self._range.value)
            cmd = set_command(
                link=parse_link(self._scope.value),
                loss_model=self._loss_model.value,
                loss_probability=float(self._loss_p.value),
                burst_packets=float(self._burst.value),
                rate=rate,
                blackout=blackout,
                range_limit_m=rng if rng > 0 else None,
            )
        except (ValueError, KeyError) as exc:
            _log.warning("fault console: %s", exc)
            return
        self.send(cmd)

    # ------------------------------------------------------------------------------------ sending

    def send_all(self, cmds: Sequence[FaultCommand], duration_s: float | None) -> None:
        for cmd in cmds:
            self.send(cmd, duration_s)

    def send(self, cmd: FaultCommand, duration_s: float | None = None) -> None:
        """Publish a command; the render thread logs it (and clears it ``duration_s`` after it is applied)."""
        self._requests.put((cmd, duration_s))
        self._wake()
        try:
            self._publish(cmd)
        except Exception as exc:  # the console must survive a transport error; the log shows it
            _log.warning("fault command %s not sent: %s", cmd.request_id, exc)

    # ------------------------------------------------------------------------------------ render thread

    def drain(self, state: FleetState) -> None:
        """Log every command sent since the last pass in the state."""
        while True:
            try:
                cmd, duration = self._requests.get_nowait()
            except queue.Empty:
                break
            state.requested(cmd)
            if duration is not None:
                self._timed[cmd.request_id] = duration

    def on_answer(self, item: object) -> None:
        """Start a timed command's clock when the emulator applied it (its own time, mission s)."""
        if isinstance(item, FaultsApplied) and item.ok and item.request_id in self._timed:
            self._clear_at_s.append(item.applied_at_s + self._timed.pop(item.request_id))

    def send_due_clears(self, now_s: float) -> None:
        """Clear the timed faults whose time has come (mission s)."""
        for t in list(self._clear_at_s):
            if now_s >= t:
                self._clear_at_s.remove(t)
                self.send(clear_command(prefix="timed"))
