"""Paper mode in the trial's conditions (configs/paper_table1.toml) orders the four cases as Table 1 does.

Seeds 1-3, the four cases of the paper's Table 1: the zero-error lawnmower (dead-reckoning alone), adaptive +
cooperative, adaptive without communication, and the worst-case lawnmower at the dead-reckoned sigma of its
own survey. Table 1 (path per vehicle): zero-error 1363 / 1387 m < adaptive + cooperative 1920 / 1958 m <
adaptive, not cooperative 2279 / 2278 m < worst case 2565 / 2563 m.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from simulation.experiments import run_cases
from tests.conftest import REPO

CONFIG = str(REPO / "configs" / "paper_table1.toml")
SEEDS = (1, 2, 3)
CASES = {
    "zero-error": ('mission.planner="zero-error"', "channel.comms=false"),
    "adaptive + cooperative": ('mission.planner="adaptive"', "channel.comms=true"),
    "adaptive, no communication": ('mission.planner="adaptive"', "channel.comms=false"),
    "worst-case": ('mission.planner="worst-case"', "channel.comms=true"),
}

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]


@pytest.fixture(scope="module")
def results() -> dict[str, list[dict[str, Any]]]:
    runs = run_cases([(label, CONFIG, s, ov) for label, ov in CASES.items() for s in SEEDS], workers=2)
    out: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        out.setdefault(r["label"], []).append(r)
    return out


def _mean_path(runs: list[dict[str, Any]]) -> float:
    return float(np.mean([v["path_length_m"] for r in runs for v in r["vehicles"].values()]))


def test_paper_mode_orders_the_four_cases_as_table1(results: dict[str, list[dict[str, Any]]]) -> None:
    paths = [_mean_path(results[label]) for label in CASES]
    assert paths == sorted(paths) and len(set(paths)) == len(paths), dict(zip(CASES, paths, strict=True))


def test_paper_mode_reports_the_trials_coverage(results: dict[str, list[dict[str, Any]]]) -> None:
    for label, runs in results.items():
        for r in runs:
            assert r["criterion"] and r["pass_credit"] == "per-sample"
            for v in r["vehicles"].values():
                # The trial's ground truth is recorded beside ours; the adaptive cases reach the completion value
                # by their own estimate, the zero-error lawnmower does not (nor did it in the trial: 93.9 %).
                assert 0.5 < v["truth_trial"]["mean_confidence"] <= 1.0
                if label.startswith("adaptive"):
                    assert v["complete"] and v["estimate"]["mean_confidence"] >= 0.99
        if label == "zero-error":
            assert all(v["truth_trial"]["mean_confidence"] < 0.97 for r in runs for v in r["vehicles"].values())
