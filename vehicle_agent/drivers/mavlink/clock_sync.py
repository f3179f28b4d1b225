"""Mapping a remote clock (an autopilot's boot time) onto the agent's clock, robustly.

agent time = remote time + offset, with offset = the smallest ``rx_time - remote_time`` over the last
samples: latency is never negative, so the lowest-latency sample bounds the true offset from above and
the minimum converges to it. A reboot (the remote clock goes backwards) re-anchors the mapping once
enough samples agree, so one corrupt timestamp cannot move the clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

__all__ = ["ClockMapping", "ClockSync"]


@dataclass(frozen=True, slots=True)
class ClockMapping:
    """Result of :meth:`ClockSync.map`: the agent time (None while a clock change is being confirmed)."""

    t_s: float | None
    event: Literal["none", "anchor", "reboot", "jump"]


class ClockSync:
    """Maps one remote clock (an autopilot's boot time, s) onto the agent clock.

    offset = min over the last ``window`` consistent samples of (rx_agent_s - remote_s); a message sent
    at remote time r is then at agent time r + offset. A sample whose remote time went backwards by more
    than ``tolerance_s`` (a reboot), or whose offset is more than ``tolerance_s`` *below* the estimate
    (the remote clock jumped ahead), is held back until ``confirm`` consecutive samples agree on a new
    offset, so a single forged or corrupt timestamp cannot move the clock. A sample whose offset is
    *above* the estimate is a late delivery and is mapped with the current offset; if such samples
    persist for ``tolerance_s`` worth of their own remote time ``restart_after`` times over (a reboot
    that happened during a long outage: boot time is ahead of where it was, yet behind where it should
    be), the clock re-anchors on them as a reboot too.

    Args:
        tolerance_s: largest disagreement that is still jitter (agent s; at a time scale k, wall jitter
            is multiplied by k).
        window: samples kept for the minimum.
        confirm: agreeing samples needed to accept a clock change.
        restart_after: see above.
    """

    def __init__(self, *, tolerance_s: float = 2.0, window: int = 64, confirm: int = 3,
                 restart_after: float = 3.0) -> None:
        self._tol = tolerance_s
        self._window: deque[float] = deque(maxlen=window)
        self._confirm = confirm
        self._restart_span_s = restart_after * tolerance_s
        self._offset: float | None = None
        self._last_remote = -math.inf
        self._cand: list[tuple[float, float]] = []  # (remote_s, offset) of a pending clock change
        self._late: list[tuple[float, float]] = []  # (remote_s, offset) of persistently late samples

    @property
    def offset_s(self) -> float | None:
        """agent time - remote time (s), None before the first sample."""
        return self._offset

    def map(self, remote_s: float, rx_agent_s: float) -> ClockMapping:
        """The agent time of remote time ``remote_s``, received at agent time ``rx_agent_s``."""
        sample = rx_agent_s - remote_s
        if self._offset is None:
            self._anchor([(remote_s, sample)])
            return ClockMapping(remote_s + sample, "anchor")
        backwards = remote_s < self._last_remote - self._tol
        if backwards or sample < self._offset - self._tol:
            self._late.clear()
            if self._cand and (abs(sample - min(o for _, o in self._cand)) > self._tol
                               or remote_s < self._cand[-1][0] - self._tol):
                self._cand.clear()
            self._cand.append((remote_s, sample))
            del self._cand[:-256]
            if len(self._cand) < self._confirm:
                return ClockMapping(None, "none")
            event: Literal["reboot", "jump"] = "reboot" if self._cand[0][0] < self._last_remote else "jump"
            self._anchor(self._cand)
            return ClockMapping(remote_s + self._offset, event)
        self._cand.clear()
        if sample > self._offset + self._tol:
            if self._late and abs(sample - min(o for _, o in self._late)) > self._tol:
                self._late.clear()
            self._late.append((remote_s, sample))
            del self._late[:-1024]
            if self._late[-1][0] - self._late[0][0] >= self._restart_span_s:
                self._anchor(self._late)
                return ClockMapping(remote_s + self._offset, "reboot")
            self._last_remote = max(self._last_remote, remote_s)
            return ClockMapping(remote_s + self._offset, "none")
        self._late.clear()
        self._window.append(sample)
        self._offset = min(self._window)
        self._last_remote = max(self._last_remote, remote_s)
        return ClockMapping(remote_s + self._offset, "none")

    def _anchor(self, samples: Sequence[tuple[float, float]]) -> None:
        self._window.clear()
        self._window.extend(o for _, o in samples)
        self._offset = min(self._window)
        self._last_remote = max(r for r, _ in samples)
        self._cand = []
        self._late = []
