"""Two vehicles, in process: cooperation pays, the estimates stay consistent, and loss costs little.

Full-length missions of configs/two_vehicles.toml (no scheduled surfacing; GPS only when a leg's predicted
cross-track sigma would exceed 10 m, and never on the loss cases' fixed path), two seeds each, run once for the
module in two worker processes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from simulation.experiments import run_cases
from tests.conftest import REPO

CONFIG = str(REPO / "configs" / "two_vehicles.toml")
SEEDS = (1, 2)
# The loss cases fly one fixed path and never surface (a lawnmower surfaces on demand when its predicted sigma
# passes the bound, which it would at full loss): only the channel differs between them.
_SAME_PATH = ('mission.planner="zero-error"', "channel.comms=true", "planner.surface_above_sigma_m=0.0")
CASES = {
    "coop": ('mission.planner="adaptive"', "channel.comms=true"),
    "alone": ('mission.planner="adaptive"', "channel.comms=false"),
    "loss0": (*_SAME_PATH, "channel.loss_probability=0.0"),
    "loss50": (*_SAME_PATH, "channel.loss_probability=0.5"),
    "loss100": (*_SAME_PATH, "channel.loss_probability=1.0"),
}

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]


@pytest.fixture(scope="module")
def results() -> dict[str, list[dict[str, Any]]]:
    runs = run_cases([(label, CONFIG, s, ov) for label, ov in CASES.items() for s in SEEDS], history=True, workers=2)
    out: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        out.setdefault(r["label"], []).append(r)
    return out


def _vehicles(results: dict[str, list[dict[str, Any]]], label: str) -> list[dict[str, Any]]:
    return [v for r in results[label] for v in r["vehicles"].values()]


def test_cooperation_shortens_the_survey_and_both_complete_in_truth(results: dict[str, list[dict[str, Any]]]) -> None:
    coop, alone = _vehicles(results, "coop"), _vehicles(results, "alone")
    p1 = results["coop"][0]["criterion"]["p1"]
    for v in coop + alone:
        assert v["truth"]["fraction_covered"] > p1, v["truth"]
        assert v["complete"]
    path_coop = np.mean([v["path_length_m"] for v in coop])
    path_alone = np.mean([v["path_length_m"] for v in alone])
    assert path_coop < 0.95 * path_alone, (path_coop, path_alone)
    for v in coop:
        assert v["acomms"]["received"] > 100 and v["acomms"]["max_packet_bytes"] <= 64
        # Cooperation keeps the predicted cross-track sigma under the surfacing bound: no GPS needed.
        assert v["gps_fixes"] == 0


def test_estimates_are_consistent_at_0_and_50_percent_loss(results: dict[str, list[dict[str, Any]]]) -> None:
    for label in ("loss0", "loss50", "coop"):
        inside = [v["nees"]["inside_95"] * v["nees"]["keyframes"] for v in _vehicles(results, label)]
        total = sum(v["nees"]["keyframes"] for v in _vehicles(results, label))
        assert sum(inside) / total >= 0.90, (label, [v["nees"] for v in _vehicles(results, label)])


def test_half_the_packets_lost_costs_little_uncertainty(results: dict[str, list[dict[str, Any]]]) -> None:
    def final(label: str) -> float:
        return float(np.mean([v["history"]["smoothed_trace_m2"][-1] for v in _vehicles(results, label)]))

    assert final("loss50") <= 1.15 * final("loss0"), (final("loss50"), final("loss0"))
    # And it is communication that keeps it small: the same path with every packet lost is far worse.
    assert final("loss100") > 2 * final("loss0")
