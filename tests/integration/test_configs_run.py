"""Every config in configs/ is executable documentation: it loads and runs (shortened)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.config import load_config
from simulation.runner import run_mission
from tests.conftest import REPO

CONFIGS = sorted((REPO / "configs").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_runs_shortened(path: Path) -> None:
    cfg = load_config(path, ["mission.max_duration_s=400"])
    res = run_mission(cfg)
    for v in res["vehicles"].values():
        assert v["duration_s"] >= 399
        assert v["path_length_m"] > 200
        assert v["truth"]["mean_confidence"] > 0.5  # the sonar recorded something
