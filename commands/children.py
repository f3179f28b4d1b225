"""The processes ``fleet up`` starts: each in its own process group, its output in a log, none outliving us.

Stopping a process: SIGINT to its group, then SIGTERM, then SIGKILL, each after a timeout. No child
outlives the launcher even if the launcher is killed: each child asks the kernel for SIGTERM when its
parent dies (``PR_SET_PDEATHSIG``).

Concurrency: used by the launcher's one thread.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from fleet.process_kit import strip_time_prefix

__all__ = ["Child", "report_exits", "restart_child", "start_child", "stop_all", "wait_for_line"]

_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """In the child, before exec: SIGTERM when the launcher dies (and exit now if it already has)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the launcher's own shutdown still stops its children
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


@dataclass
class Child:
    """One started piece of the fleet (and, after a crash, the same piece started again)."""

    role: str
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    log: IO[bytes]
    read_offset: int = 0
    argv: tuple[str, ...] = ()
    env: dict[str, str] | None = None
    restarts: int = 0

    @property
    def label(self) -> str:
        return self.role if self.role == self.name else f"{self.role} {self.name}"

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def new_lines(self) -> list[str]:
        """The complete lines its log gained since the last call, without their time stamps."""
        try:
            with self.log_path.open("rb") as f:
                f.seek(self.read_offset)
                data = f.read()
        except OSError:
            return []
        end = data.rfind(b"\n") + 1
        self.read_offset += end
        return [strip_time_prefix(x) for x in data[:end].decode(errors="replace").splitlines()]

    def last_line(self) -> str:
        return (self.log_text().strip().splitlines() or ["(no output)"])[-1]


def report_exits(children: Sequence[Child]) -> bool:
    """One error line per child that exited when it should not have; True if there was any."""
    for c in children:
        print(f"error: {c.label} exited with {c.proc.returncode}: {c.last_line()}", file=sys.stderr)
    return bool(children)


def _spawn(argv: Sequence[str], log: IO[bytes], env: dict[str, str]) -> subprocess.Popen[bytes]:
    parent = os.getpid()
    return subprocess.Popen(
        [sys.executable, "-m", "commands.cli", *argv],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=env,
        start_new_session=True,  # its own process group: Ctrl-C reaches the launcher only, which then stops it
        preexec_fn=lambda: _die_with_parent(parent),
    )


def start_child(role: str, name: str, argv: list[str], logs: Path, env: dict[str, str]) -> Child:
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / (f"{role}.log" if role == name else f"{role}_{name}.log")
    log = log_path.open("wb")
    return Child(role, name, _spawn(argv, log, env), log_path, log, argv=tuple(argv), env=env)


def restart_child(child: Child) -> None:
    """Start ``child`` again with the same arguments, its output appended to the same log."""
    _signal_group(child, signal.SIGKILL)  # anything the crashed one left in its group
    child.log.write(f"--- restarted ({child.restarts + 1}) after exit {child.proc.returncode} ---\n".encode())
    child.log.flush()
    child.proc = _spawn(child.argv, child.log, child.env or dict(os.environ))
    child.restarts += 1


def _signal_group(child: Child, sig: int) -> None:
    try:
        os.killpg(child.proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_all(children: Sequence[Child], *, grace_s: float = 10.0, term_s: float = 5.0) -> None:
    """SIGINT to every running child's group, then SIGTERM after ``grace_s``, then SIGKILL after ``term_s``."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, term_s), (signal.SIGKILL, 5.0)):
        running = [c for c in children if c.proc.poll() is None]
        if not running:
            break
        for c in running:
            _signal_group(c, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in running):
            time.sleep(0.05)
    for c in children:  # reap, and take down anything left in the groups
        if c.proc.poll() is None:
            c.proc.wait(timeout=5.0)
        _signal_group(c, signal.SIGKILL)
        c.log.close()


def wait_for_line(child: Child, prefix: str, timeout_s: float) -> str | None:
    """The rest of the first line of ``child``'s log that starts with ``prefix`` (after its time stamp), or
    None when the child exits or ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for raw in child.log_text().splitlines():
            line = strip_time_prefix(raw)
            if line.startswith(prefix):
                return line[len(prefix) :].strip()
        if child.proc.poll() is not None:
            return None
        time.sleep(0.1)
    return None
