"""The vehicle's compiled kernels (numba ``@njit(cache=True)``): which modules hold them and what the cache did.

numba compiles a kernel the first time it is called with a new signature and keeps the machine code in its
on-disk cache (``__pycache__`` beside the module, or ``NUMBA_CACHE_DIR``). On a machine where the cache is
cold that first call costs tens of seconds for the whole vehicle: too long to happen once the mission clock
runs (``fleet compile`` and ``fleet up`` compile first, :mod:`simulation.warmup`). :func:`cache_report`
says, for the kernels this process has called, how many signatures came from the cache and how many were
compiled.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Final

__all__ = ["KERNEL_MODULES", "CacheReport", "cache_report", "dispatchers"]

# Every module of the package with an @njit kernel (a test checks the list against the sources).
KERNEL_MODULES: Final = (
    "vehicle_agent.chain_solver",
    "vehicle_agent.coverage_kernels",
    "vehicle_agent.planning_kernels",
    "vehicle_agent.pose2_kernels",
    "vehicle_agent.reading_model",
    "vehicle_agent.swath",
)


def dispatchers() -> dict[str, Any]:
    """Every kernel of :data:`KERNEL_MODULES` by its dotted name (numba dispatchers; importing loads them)."""
    from numba.core.registry import CPUDispatcher

    out: dict[str, Any] = {}
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == name:
                out[f"{name}.{attr}"] = value
    return out


@dataclass(frozen=True)
class CacheReport:
    """What numba did for the kernels this process called.

    Attributes:
        kernels: Kernels with at least one signature in this process. A kernel called only from other
            kernels gets signatures of its own when its callers are compiled, none when they are loaded
            from the cache (their machine code carries it): a cold cache counts more kernels than a warm one.
        signatures: Their signatures.
        from_cache: Signatures loaded from the on-disk cache.
        compiled: Signatures compiled (not in the cache, or the cache was stale).
        cache_dirs: Where the cache of these kernels is.
    """

    kernels: int
    signatures: int
    from_cache: int
    compiled: int
    cache_dirs: tuple[str, ...]


def cache_report() -> CacheReport:
    kernels = signatures = hits = misses = 0
    dirs: set[str] = set()
    for d in dispatchers().values():
        sigs = len(d.signatures)
        if not sigs:
            continue
        st = d.stats
        kernels += 1
        signatures += sigs
        hits += sum(st.cache_hits.values())
        misses += sum(st.cache_misses.values())
        dirs.add(str(st.cache_path))
    return CacheReport(kernels, signatures, hits, misses, tuple(sorted(dirs)))
