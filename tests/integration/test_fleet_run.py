"""`fleet run` end to end: outputs, determinism, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from commands.cli import main
from fleet.config import load_config
from simulation.runner import VehicleRun
from tests.conftest import REPO
from vehicle_agent.reading_model import SingleReadingModel

CONFIG = str(REPO / "configs" / "single_auv.toml")


@pytest.mark.slow
def test_fleet_run_writes_results_and_pictures(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", CONFIG, "--out", str(out), "--quiet", "--planner", "worst-case", "--seed", "2"]) == 0
    res = json.loads((out / "result.json").read_text())
    assert res["planner"] == "worst-case" and res["seed"] == 2
    v = res["vehicles"]["auv1"]
    for key in ("path_length_m", "duration_s", "complete", "gps_fixes", "final_cov_trace_m2"):
        assert key in v
    for part in ("estimate", "truth"):
        assert 0.0 <= v[part]["fraction_covered"] <= 1.0
        assert 0.5 <= v[part]["mean_confidence"] <= 1.0
    assert v["gps_fixes"] > 10 and v["path_length_m"] > 2000
    for name in ("auv1_estimate_coverage.png", "auv1_truth_coverage.png", "auv1_tracks.png"):
        assert (out / name).stat().st_size > 5000


def test_same_seed_same_result(tmp_path: Path) -> None:
    args = ["--quiet", "--set", "mission.max_duration_s=900"]
    assert main(["run", CONFIG, "--out", str(tmp_path / "a"), *args]) == 0
    assert main(["run", CONFIG, "--out", str(tmp_path / "b"), *args]) == 0
    assert main(["run", CONFIG, "--out", str(tmp_path / "c"), "--seed", "9", *args]) == 0
    a, b, c = (json.loads((tmp_path / d / "result.json").read_text()) for d in "abc")
    assert a == b
    assert a["vehicles"]["auv1"]["path_length_m"] != c["vehicles"]["auv1"]["path_length_m"]


def test_bad_config_is_one_line_on_stderr(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "commands.cli", "run", CONFIG, "--out", str(tmp_path), "--set", "vehicles.auv1.speed_mps=-2"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["error: vehicles.auv1.speed_mps must be a speed in (0, 5] m/s, got -2.0"]


def test_nonfinite_readings_are_rejected_counted_and_the_mission_continues(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEET_STRICT", "0")
    cfg = load_config(CONFIG, ["mission.max_duration_s=700"])
    model = SingleReadingModel.from_config(cfg)
    run = VehicleRun("auv1", cfg, cfg.vehicles["auv1"], model, np.random.default_rng(1))
    for _ in range(100):
        run.step()
    run.sim.inject_nonfinite("dvl", 5)
    run.sim.inject_nonfinite("compass", 3)
    run.sim.inject_nonfinite("gps", 2)
    while not run.done:
        run.step()
    s = run.result().as_dict()
    assert s["rejected"] == {"compass_nonfinite": 3, "dvl_nonfinite": 5, "gps_nonfinite": 2}
    b = run.estimator.belief()
    assert np.isfinite([b.east_m, b.north_m, b.yaw_rad]).all() and np.isfinite(b.cov_en_m2).all()
    assert s["duration_s"] >= 699
    assert np.isfinite(s["estimate"]["mean_confidence"])
