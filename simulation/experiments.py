"""Planner comparisons: the same missions on several seeds, run in parallel worker processes."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.config import load_config
from simulation.executors import iter_jobs, map_jobs
from simulation.runner import run_mission

__all__ = [
    "TunedLawnmower",
    "compare_planners",
    "complete_in_truth",
    "run_cases",
    "summarize",
    "summarize_by_label",
    "tune_lawnmower",
]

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


def run_cases(
    cases: Sequence[Case], *, history: bool = False, workers: int | None = None, cache_dir: Path | None = None,
    executor: Executor | None = None,
) -> list[dict[str, Any]]:
    """Run labelled missions (config, seed, overrides) in worker processes, or through ``executor``; results
    carry their ``label``.

    With ``cache_dir``, a mission whose result is already there (same label, config text, seed, overrides and
    history flag) is read instead of run, and every new result is written there as it comes: a long
    experiment that was interrupted resumes where it stopped.
    """
    out: list[dict[str, Any] | None] = [None] * len(cases)
    keys = [_cache_key(c, history) for c in cases] if cache_dir is not None else []
    todo = []
    for i in range(len(cases)):
        hit = cache_dir / f"{keys[i]}.json" if cache_dir is not None else None
        if hit is not None and hit.exists():
            out[i] = json.loads(hit.read_text())
        else:
            todo.append(i)
    jobs = [(cases[i], history) for i in todo]
    for i, r in zip(todo, iter_jobs(_case, jobs, executor=executor, workers=workers), strict=True):
        out[i] = r
        if cache_dir is not None:
            cache_dir.mkdir(parents=True, exist_ok=True)
            (cache_dir / f"{keys[i]}.json").write_text(json.dumps(r))
    return [r for r in out if r is not None]


def _cache_key(case: Case, history: bool) -> str:
    label, config, seed, overrides = case
    text = Path(config).read_text()
    blob = json.dumps([label, text, seed, list(overrides), history])
    return hashlib.sha1(blob.encode()).hexdigest()[:20]


def summarize_by_label(results: list[dict[str, Any]]) -> dict[str, dict[str, tuple[float, float]]]:
    """Like :func:`summarize`, keyed by each result's ``label``."""
    relabelled = [{**r, "planner": r["label"]} for r in results]
    return summarize(relabelled)


def complete_in_truth(result: dict[str, Any]) -> bool:
    """Every vehicle of a mission completes the strict criterion in truth (more than P1 of cells covered)."""
    p1 = result["criterion"]["p1"]
    return all(v["truth"]["fraction_covered"] > p1 for v in result["vehicles"].values())


@dataclass(frozen=True)
class TunedLawnmower:
    """The oracle lawnmower of :func:`tune_lawnmower`.

    Attributes:
        sigma_m: the smallest planning sigma (to ``tol_m``) whose lawnmower completed in truth on every seed;
            NaN when not even ``hi_m`` did (``runs`` are then the missions at ``hi_m`` that were run).
        runs: the missions at that sigma, one per seed (labelled ``label``).
        evaluations: every sigma tried, with whether it passed and the seeds run for it (in order).
    """

    sigma_m: float
    runs: list[dict[str, Any]]
    evaluations: list[tuple[float, bool, list[int]]]


def tune_lawnmower(
    config: str | Path,
    seeds: Sequence[int],
    *,
    hi_m: float,
    overrides: Sequence[str] = (),
    tol_m: float = 0.25,
    label: str = "tuned lawnmower",
    workers: int = 2,
    cache_dir: Path | None = None,
    executor: Executor | None = None,
) -> TunedLawnmower:
    """The smallest constant sigma whose worst-case lawnmower completes in truth on every seed, by bisection.

    An oracle for results only: it needs the truth of every seed, which no vehicle has. It is the best a
    fixed plan of this family can do with hindsight. Bisection assumes that a lawnmower planned for more
    sigma (closer tracks) completes wherever one planned for less does; ``hi_m`` is tried first.
    A sigma fails as soon as one seed fails; seeds that failed before are run first, ``workers`` at a time.

    Args:
        config: the mission config.
        seeds: the experiment's seeds.
        hi_m: a sigma known (or expected) to pass, such as the derived worst case.
        overrides: extra ``--set`` overrides for every mission (the planner and sigma are set here).
        tol_m: bisection stops when the bracket is narrower than this.
        label: the label of the returned runs.
        workers: worker processes.
        cache_dir: as for :func:`run_cases`.
        executor: as for :func:`run_cases` (``workers`` missions are still handed to it at a time).
    """
    fails: dict[int, int] = {}
    evaluations: list[tuple[float, bool, list[int]]] = []

    def trial(sigma: float) -> tuple[bool, list[dict[str, Any]]]:
        ov = (*overrides, 'mission.planner="worst-case"', f"planner.worst_case_sigma_m={sigma}")
        order = sorted(seeds, key=lambda s: -fails.get(s, 0))
        done: list[dict[str, Any]] = []
        for i in range(0, len(order), workers):
            batch = order[i : i + workers]
            rs = run_cases(
                [(label, str(config), s, ov) for s in batch], workers=min(workers, len(batch)), cache_dir=cache_dir,
                executor=executor,
            )
            done += rs
            bad = [r["seed"] for r in rs if not complete_in_truth(r)]
            for s in bad:
                fails[s] = fails.get(s, 0) + 1
            if bad:
                evaluations.append((sigma, False, [r["seed"] for r in done]))
                return False, done
        evaluations.append((sigma, True, [r["seed"] for r in done]))
        return True, sorted(done, key=lambda r: int(r["seed"]))

    ok, best = trial(hi_m)
    if not ok:  # not even the upper end passes: no sigma of the bracket does (sigma_m is NaN)
        return TunedLawnmower(math.nan, best, evaluations)
    lo, hi = 0.0, float(hi_m)
    ok0, runs0 = trial(lo)
    if ok0:
        return TunedLawnmower(lo, runs0, evaluations)
    while hi - lo > tol_m:
        mid = round(0.5 * (lo + hi) / tol_m) * tol_m
        if mid <= lo or mid >= hi:
            break
        ok, runs = trial(mid)
        if ok:
            hi, best = mid, runs
        else:
            lo = mid
    return TunedLawnmower(hi, best, evaluations)
