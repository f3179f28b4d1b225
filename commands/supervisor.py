"""``fleet up``'s supervisor: a piece of the fleet that crashes is started again with the same arguments.

An agent, the emulator, the simulator, the dashboard or the recorder that exits with a failure (a signal
such as ``kill -9`` or the out-of-memory killer's, or a non-zero status) is restarted at most
``max_restarts`` times, after a back-off that doubles from ``first_delay_s`` (0: at once) up to
``max_delay_s``; each restart is one printed line, and :attr:`Supervisor.restarts` counts them for
``result.json``. What a restarted piece starts from is its own business: an agent resumes from its
journal, the simulator from its journal, the emulator from its checkpoint. A ``fleet mavsim`` is not
restarted (a simulated autopilot that starts again would be a vehicle back at its start); neither is a
piece that ended of itself (status 0) or was stopped by the launcher.

Concurrency: used by the launcher's one thread.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from commands.children import Child, restart_child

__all__ = ["RestartPolicy", "Supervisor", "exit_text"]

_RESTARTED_ROLES = frozenset({"agent", "emulator", "sim", "dashboard", "recorder"})


@dataclass(frozen=True, kw_only=True)
class RestartPolicy:
    """How often and how soon a crashed piece is started again."""

    max_restarts: int = 3
    first_delay_s: float = 0.0
    max_delay_s: float = 8.0

    def delay_s(self, restarts_so_far: int) -> float:
        """Wait before restart number ``restarts_so_far + 1`` (s): 0, 1, 2, 4... with the defaults."""
        if restarts_so_far == 0:
            return self.first_delay_s
        return min(self.max_delay_s, max(1.0, self.first_delay_s) * 2.0 ** (restarts_so_far - 1))


def exit_text(returncode: int | None) -> str:
    """``-9 (SIGKILL)`` for a signal, the status otherwise."""
    if returncode is None or returncode >= 0:
        return str(returncode)
    try:
        return f"{returncode} ({signal.Signals(-returncode).name})"
    except ValueError:
        return str(returncode)


class Supervisor:
    """Watches the fleet's pieces and restarts those that crash (see the module docstring)."""

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self._due: dict[int, float] = {}  # id(child) -> monotonic time of its restart

    @staticmethod
    def crashed(child: Child) -> bool:
        rc = child.proc.poll()
        return rc is not None and rc != 0

    def restartable(self, child: Child) -> bool:
        return child.role in _RESTARTED_ROLES

    def tick(self, children: Sequence[Child]) -> list[Child]:
        """Restart the crashed pieces whose back-off is over; the ones that crashed once too often."""
        now = time.monotonic()
        given_up: list[Child] = []
        for c in children:
            if not self.crashed(c) or not self.restartable(c):
                continue
            if c.restarts >= self.policy.max_restarts:
                given_up.append(c)
                continue
            due = self._due.setdefault(id(c), now + self.policy.delay_s(c.restarts))
            if now < due:
                continue
            rc = c.proc.returncode
            restart_child(c)
            del self._due[id(c)]
            print(f"{c.label}: exited with {exit_text(rc)}; restarted ({c.restarts} of "
                  f"{self.policy.max_restarts}, pid {c.proc.pid})", flush=True)
        return given_up

    def pending(self, child: Child) -> bool:
        """Whether ``child`` crashed and will be restarted (it is not gone for good)."""
        return self.crashed(child) and self.restartable(child) and child.restarts < self.policy.max_restarts

    @staticmethod
    def restarts(children: Sequence[Child]) -> dict[str, int]:
        """Restarts per piece (``result.json``'s ``distributed.restarts``)."""
        return {c.label: c.restarts for c in children}

    @staticmethod
    def give_up(children: Sequence[Child]) -> None:
        for c in children:
            print(f"error: {c.label} exited with {exit_text(c.proc.returncode)} after {c.restarts} restarts: "
                  f"{c.last_line()}", file=sys.stderr)
