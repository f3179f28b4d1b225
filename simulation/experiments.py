"""Planner comparisons: the same missions on several seeds, run in parallel worker processes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

from fleet.config import load_config
from simulation.executors import map_jobs
from simulation.runner import run_mission

__all__ = ["compare_planners", "run_cases", "summarize", "summarize_by_label"]

PLANNERS: tuple[str, ...] = ("adaptive", "zero-error", "worst-case")


def _one(args: tuple[str, str, int, tuple[str, ...]]) -> dict[str, Any]:
    config, planner, seed, overrides = args
    cfg = load_config(config, [*overrides, f"mission.seed={seed}", f'mission.planner="{planner}"'])
    return run_mission(cfg)


def compare_planners(
    config: str | Path,
    seeds: Sequence[int],
    *,
    planners: Sequence[str] = PLANNERS,
    overrides: Sequence[str] = (),
    workers: int | None = None,
    executor: Executor | None = None,
) -> list[dict[str, Any]]:
    """Every planner on every seed; one result dict (as ``run_mission`` returns) per run.

    ``executor``: where the runs go (:mod:`simulation.executors`); default a local pool of ``workers``.
    """
    jobs = [(str(config), p, s, tuple(overrides)) for p in planners for s in seeds]
    return map_jobs(_one, jobs, executor=executor, workers=workers)


def _mean_std(xs: list[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    s = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return m, s


def summarize(results: list[dict[str, Any]]) -> dict[str, dict[str, tuple[float, float]]]:
    """Per planner, mean and std over runs (and vehicles) of the headline figures."""
    by: dict[str, dict[str, list[float]]] = {}
    for r in results:
        for v in r["vehicles"].values():
            d = by.setdefault(r["planner"], {})
            for key, val in (
                ("path_length_m", v["path_length_m"]),
                ("truth_fraction_covered", v["truth"]["fraction_covered"]),
                ("truth_mean_confidence", v["truth"]["mean_confidence"]),
                ("estimate_fraction_covered", v["estimate"]["fraction_covered"]),
                ("truth_complete", 1.0 if v["truth"]["fraction_covered"] > r["criterion"]["p1"] else 0.0),
                ("estimate_complete", 1.0 if v["complete"] else 0.0),
                ("duration_s", v["duration_s"]),
                ("gps_fixes", v.get("gps_fixes", 0)),
            ):
                d.setdefault(key, []).append(float(val))
    return {p: {k: _mean_std(v) for k, v in d.items()} for p, d in by.items()}


Case = tuple[str, str, int, tuple[str, ...]]  # (label, config path, seed, overrides)


def _case(args: tuple[Case, bool]) -> dict[str, Any]:
    (label, config, seed, overrides), history = args
    cfg = load_config(config, [*overrides, f"mission.seed={seed}"])
    result = run_mission(cfg, history=history)
    result["label"] = label
    return result


def run_cases(cases: Sequence[Case], *, history: bool = False, workers: int | None = None,
              executor: Executor | None = None) -> list[dict[str, Any]]:
    """Run labelled missions (config, seed, overrides) in worker processes; results carry their ``label``."""
    jobs = [(c, history) for c in cases]
    return map_jobs(_case, jobs, executor=executor, workers=workers)


def summarize_by_label(results: list[dict[str, Any]]) -> dict[str, dict[str, tuple[float, float]]]:
    """Like :func:`summarize`, keyed by each result's ``label``."""
    relabelled = [{**r, "planner": r["label"]} for r in results]
    return summarize(relabelled)
