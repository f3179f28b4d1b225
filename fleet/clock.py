"""One clock abstraction: simulated time for experiments, scaled wall time for the distributed runtime.

A :class:`SimClock` advances only when told (the in-process runner); a :class:`ScaledClock` maps wall time
onto mission time at a fixed time scale (``scale = 10`` runs ten mission seconds per wall second), so
every process of a distributed simulation that shares the epoch and the scale agrees on the mission time
and acoustic delays stay correct.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

__all__ = ["Clock", "ScaledClock", "SimClock"]


class Clock(Protocol):
    def now_s(self) -> float:
        """Mission time (s)."""
        ...

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until mission time ``t_s``; False if ``stop`` was set first."""
        ...


class SimClock:
    """Simulated time, advanced explicitly; never waits."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = t0_s

    def now_s(self) -> float:
        return self._t

    def advance_to(self, t_s: float) -> None:
        if t_s < self._t:
            raise ValueError(f"simulated time cannot go back from {self._t} to {t_s}")
        self._t = t_s

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        self.advance_to(max(t_s, self._t))
        return not (stop is not None and stop.is_set())


class ScaledClock:
    """Mission time = ``scale`` × (wall time − ``epoch_wall_s``)."""

    def __init__(self, scale: float = 1.0, epoch_wall_s: float | None = None) -> None:
        if not scale > 0:
            raise ValueError(f"time scale must be > 0, got {scale!r}")
        self.scale = scale
        self.epoch_wall_s = time.time() if epoch_wall_s is None else epoch_wall_s

    def now_s(self) -> float:
        return (time.time() - self.epoch_wall_s) * self.scale

    def wall_time_of(self, t_s: float) -> float:
        return self.epoch_wall_s + t_s / self.scale

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        while True:
            delay = self.wall_time_of(t_s) - time.time()
            if delay <= 0:
                return True
            if stop is not None:
                if stop.wait(min(delay, 0.5)):
                    return False
            else:
                time.sleep(min(delay, 0.5))
