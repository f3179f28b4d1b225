"""Where the experiments' missions run: a local process pool, or an existing Dask cluster.

A sweep is a list of independent missions, each a picklable job for a module-level function; an executor
is anything with ``concurrent.futures.Executor.map`` (results in the order of the jobs). Two kinds:

* a local :class:`~concurrent.futures.ProcessPoolExecutor` (the default; one worker per core, or serial
  when there is one job or one core), and
* a Dask ``distributed`` cluster that is already running, given its scheduler's address
  (``tcp://HOST:8786``): :func:`open_executor` connects a client and maps the jobs through its
  ``concurrent.futures`` view. Every worker needs this package installed (the same version) and the
  configs at the same paths. ``distributed`` is an optional dependency (the ``dask`` extra), imported only
  here and only when an address is given.

Dask rather than Ray: the missions are plain CPU-bound Python functions with small arguments and JSON-like
results, which is exactly ``Executor.map``; ``distributed`` is pure Python (a few MB, no daemons beyond its
scheduler and workers), its client *is* a ``concurrent.futures`` executor, and a cluster is two commands
(``dask scheduler``, ``dask worker ADDRESS``) or a ``LocalCluster`` in a test. Ray's wheel is a large
binary with its own object store and raylet processes, more than a sweep of independent missions needs.

The same jobs give the same results on either executor: each mission is seeded by its own config and
runs in a fresh worker interpreter state (no global state is shared between missions).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

__all__ = ["iter_jobs", "map_jobs", "open_executor"]

J = TypeVar("J")
R = TypeVar("R")


@contextmanager
def open_executor(address: str | None = None, *, workers: int | None = None) -> Iterator[Executor]:
    """An executor for a sweep, closed on exit.

    Args:
        address: the scheduler of a running Dask cluster (``tcp://HOST:PORT``); None: a local process pool.
        workers: the local pool's size (default: one per core); ignored with an address.

    Raises:
        RuntimeError: an address was given and ``distributed`` is not installed (``pip install
            'seabed-fleet[dask]'``).
    """
    if address is None:
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
            yield pool
        return
    try:
        from distributed import Client
    except ImportError as exc:
        raise RuntimeError(f"a Dask scheduler address ({address}) needs the dask extra: "
                           "pip install 'seabed-fleet[dask]'") from exc
    with Client(address, set_as_default=False) as client:
        yield client.get_executor()


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], *, executor: Executor | None = None,
             workers: int | None = None) -> list[R]:
    """``fn`` over ``jobs``, results in the order of the jobs.

    With ``executor``, through it; otherwise in a local process pool of ``workers`` (default: one per core,
    at most one per job), or in this process when that is one.
    """
    return list(iter_jobs(fn, jobs, executor=executor, workers=workers))


def iter_jobs(fn: Callable[[J], R], jobs: Sequence[J], *, executor: Executor | None = None,
              workers: int | None = None) -> Iterator[R]:
    """As :func:`map_jobs`, each result as soon as it and every earlier one are done (a caller can keep
    them as they come, so an interrupted sweep keeps what finished)."""
    if executor is not None:
        yield from executor.map(fn, jobs)
        return
    n = workers or min(len(jobs), os.cpu_count() or 1)
    if n <= 1:
        for j in jobs:
            yield fn(j)
        return
    with ProcessPoolExecutor(max_workers=n) as pool:
        yield from pool.map(fn, jobs)
