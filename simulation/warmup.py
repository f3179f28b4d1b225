"""Compile the vehicle's kernels for a mission before its clock starts.

A vehicle agent calls some 45 numba kernels (the coverage map, the smoother, the planners). On a cold
cache the first calls compile them: about a minute of one core for one agent on a 2-core machine
(``python -m bench.bench_compile``), longer for two agents and a simulator sharing the two cores. In
``fleet up`` that time used to fall after mission time 0, and the simulator flew the vehicles without
guidance meanwhile (at 10x, some 600 s of a survey's start).

:func:`compile_kernels` runs the mission itself in process, cut short to its first ``mission_s`` seconds
(the same config, planner, sensor model and channel, so the kernels see the argument types the agents will
give them), and numba writes what it compiled to its cache, where the agents' processes load it. With a
warm cache it costs a few seconds.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from fleet.config import Config
from vehicle_agent.kernels import CacheReport

__all__ = ["WARMUP_MISSION_S", "WarmupReport", "compile_kernels"]

# Long enough for every kernel a mission calls: the first leg's plan, the map's first swaths, the
# smoother's window solves and marginalisations, the cooperative updates of the first TDMA rounds.
WARMUP_MISSION_S = 300.0


@dataclass(frozen=True)
class WarmupReport:
    """One warm-up: the cache's figures and its wall time (s)."""

    cache: CacheReport
    wall_s: float

    def line(self) -> str:
        c = self.cache
        where = ", ".join(c.cache_dirs) or "no cache"
        return (f"kernels: {c.signatures} signatures of {c.kernels} kernels ready in {self.wall_s:.1f} s "
                f"({c.from_cache} from the cache, {c.compiled} compiled; cache {where})")


def compile_kernels(cfg: Config, mission_s: float = WARMUP_MISSION_S) -> WarmupReport:
    """Run ``cfg`` in process for its first ``mission_s`` s of mission time so that every kernel it calls is
    compiled (or loaded from numba's cache) and cached; the report of what numba did.

    The wall time counts the import of the kernels' modules when this call is the first to import them
    (kernels with explicit signatures are compiled, or loaded, as their module is imported)."""
    t0 = time.perf_counter()
    from simulation.runner import run_fleet  # imports (so compiles or loads) the vehicle's kernels
    from vehicle_agent.kernels import cache_report
    short = dataclasses.replace(cfg, mission=dataclasses.replace(
        cfg.mission, max_duration_s=min(mission_s, cfg.mission.max_duration_s)))
    run_fleet(short)
    return WarmupReport(cache_report(), time.perf_counter() - t0)
