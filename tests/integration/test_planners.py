"""Planners compared by ground truth on the same seeds (the true track through the deterministic curve)."""

from __future__ import annotations

from typing import Any

import pytest

from simulation.experiments import compare_planners
from tests.conftest import REPO

SEEDS = [1, 2, 3, 4, 5]


@pytest.fixture(scope="module")
def runs() -> dict[str, list[dict[str, Any]]]:
    res = compare_planners(REPO / "configs" / "single_auv.toml", SEEDS)
    by: dict[str, list[dict[str, Any]]] = {}
    for r in res:
        by.setdefault(r["planner"], []).append(r["vehicles"]["auv1"] | {"p1": r["criterion"]["p1"]})
    return by


def _paths(rows: list[dict[str, Any]]) -> float:
    return sum(r["path_length_m"] for r in rows) / len(rows)


@pytest.mark.slow
def test_adaptive_and_worst_case_complete_in_truth_on_every_seed(runs: dict[str, list[dict[str, Any]]]) -> None:
    for planner in ("adaptive", "worst-case"):
        for r in runs[planner]:
            assert r["truth"]["fraction_covered"] > r["p1"], (planner, r["truth"])
            assert r["complete"], (planner, r["estimate"])


@pytest.mark.slow
def test_adaptive_is_shorter_than_worst_case(runs: dict[str, list[dict[str, Any]]]) -> None:
    assert _paths(runs["adaptive"]) < _paths(runs["worst-case"])


@pytest.mark.slow
def test_zero_error_is_shortest_and_misses_cells(runs: dict[str, list[dict[str, Any]]]) -> None:
    zero = _paths(runs["zero-error"])
    assert zero < _paths(runs["adaptive"]) and zero < _paths(runs["worst-case"])
    # Planned for no error, it leaves cells uncovered in truth (below the completion criterion on average).
    mean_truth = sum(r["truth"]["fraction_covered"] for r in runs["zero-error"]) / len(SEEDS)
    assert mean_truth < runs["zero-error"][0]["p1"]
    assert all(r["truth"]["fraction_covered"] < 1.0 for r in runs["zero-error"])


# ---------------------------------------------------------------------------------------------- two vehicles

TWO = str(REPO / "configs" / "two_vehicles.toml")
# The strict two-vehicle mission on workspaces half as wide and 150 m long (a quarter of the time), seeds 1-3:
# the adaptive planner with cooperation against the worst-case lawnmower at the sigma the mission derives
# (its surfacing bound), both flying with the team's cooperative estimator.
HALF = (
    'vehicles.auv1.workspace="50,-60:150,-60:150,-210:50,-210"',
    'vehicles.auv2.workspace="250,-60:350,-60:350,-210:250,-210"',
    "channel.comms=true",
)
TWO_SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def two_vehicle_runs() -> dict[str, list[dict[str, Any]]]:
    from simulation.experiments import run_cases

    cases = [
        (p, TWO, s, (*HALF, f'mission.planner="{p}"')) for p in ("adaptive", "worst-case") for s in TWO_SEEDS
    ]
    by: dict[str, list[dict[str, Any]]] = {}
    for r in run_cases(cases, workers=2):
        by.setdefault(r["label"], []).append(r)
    return by


@pytest.mark.slow
def test_adaptive_is_shorter_than_the_derived_worst_case_at_equal_completeness(
    two_vehicle_runs: dict[str, list[dict[str, Any]]],
) -> None:
    paths: dict[str, list[float]] = {}
    for planner, runs in two_vehicle_runs.items():
        for r in runs:
            for v in r["vehicles"].values():
                assert v["truth"]["fraction_covered"] > r["criterion"]["p1"], (planner, r["seed"], v["truth"])
                assert v["complete"], (planner, r["seed"], v["estimate"])
                if planner == "worst-case":  # derived from the mission, not chosen
                    assert (v["planner_sigma_m"], v["planner_sigma_source"]) == (10.0, "surfacing bound")
                paths.setdefault(planner, []).append(v["path_length_m"])
    assert len(paths["adaptive"]) == len(paths["worst-case"]) == 2 * len(TWO_SEEDS)
    for seed_adaptive, seed_worst in zip(paths["adaptive"], paths["worst-case"], strict=True):
        assert seed_adaptive < seed_worst
