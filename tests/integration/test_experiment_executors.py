"""A sweep of missions on a Dask cluster gives the local process pool's results (simulation.executors).

The cluster is a ``distributed.LocalCluster`` started by the test: a scheduler and two worker processes
on 127.0.0.1, reached by its address as an existing cluster would be.
"""

from __future__ import annotations

import json
import os

import pytest
from distributed import Client, LocalCluster

from simulation.executors import map_jobs, open_executor
from simulation.experiments import PLANNERS, compare_planners
from tests.conftest import REPO

CONFIG = REPO / "configs" / "single_auv.toml"
SWEEP = {"seeds": (2,), "planners": PLANNERS, "overrides": ("mission.max_duration_s=150",)}


def _square(x: int) -> int:
    return x * x


def _pid(_: int) -> int:
    return os.getpid()


def test_map_jobs_keeps_the_order_of_the_jobs_serial_and_in_a_pool() -> None:
    jobs = [3, 1, 2, 5]
    assert map_jobs(_square, jobs, workers=1) == [9, 1, 4, 25]
    assert map_jobs(_square, jobs, workers=2) == [9, 1, 4, 25]


def test_an_address_without_the_dask_extra_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_distributed(name: str, *args: object, **kwargs: object) -> object:
        if name == "distributed":
            raise ImportError("no module named distributed")
        return real_import(name, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_distributed)
    with pytest.raises(RuntimeError, match="dask extra"), open_executor("tcp://127.0.0.1:1"):
        pass


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_sweep_on_a_dask_cluster_equals_the_local_pool() -> None:
    local = compare_planners(CONFIG, **SWEEP, workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, worker_dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        with open_executor(address) as executor:
            remote = compare_planners(CONFIG, **SWEEP, executor=executor)
            ran_in = set(map_jobs(_pid, [0, 1, 2, 3], executor=executor))
        with Client(address, set_as_default=False) as client:
            workers = set(client.run(os.getpid).values())
    assert ran_in <= workers and os.getpid() not in ran_in  # the executor's jobs run on the cluster's workers
    assert [r["planner"] for r in remote] == [r["planner"] for r in local] == list(PLANNERS)
    assert json.dumps(remote, sort_keys=True) == json.dumps(local, sort_keys=True)
