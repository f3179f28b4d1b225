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
