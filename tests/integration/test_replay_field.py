"""Replay of the paper's field logs against the authors' own ground-truth coverage map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from commands.alog import read_alog_series
from commands.cli import main
from commands.replay import read_authors_csv, replay_alog
from fleet.config import parse_polygon
from tests.conftest import FIELD_CURVE
from vehicle_agent.sensor_curve import SensorCurve

WORKSPACE = "50,-60:250,-60:250,-310:50,-310"


def test_rtk_replay_matches_authors_map(pac_field: Path, tmp_path: Path) -> None:
    out = tmp_path / "rtk.json"
    csv = tmp_path / "rtk.csv"
    rc = main([
        "replay", "--alog", str(pac_field / "best_adaptive_acomms_middle_rtk.alog"), "--xy", "RTK_X,RTK_Y",
        "--sigma", "1.0", "--workspace", WORKSPACE, "--sensor-curve", str(FIELD_CURVE),
        "--pass-credit", "per-sample", "--json", str(out), "--csv", str(csv), "--png", str(tmp_path / "rtk.png"),
    ])
    assert rc == 0
    res = json.loads(out.read_text())
    theirs = read_authors_csv(pac_field / "adaptive_acomms_middle.csv", (200, 250))
    mine = read_authors_csv(csv, (200, 250))
    assert abs(res["mean_confidence"] - theirs.mean()) <= 0.005
    assert float((np.abs(mine - theirs) <= 0.02).mean()) >= 0.95
    assert res["cells"] == 50_000
    # Path length against the sum of RTK segment lengths, computed here independently.
    s = read_alog_series(pac_field / "best_adaptive_acomms_middle_rtk.alog", ["RTK_X", "RTK_Y"])
    xs, ys = s.values["RTK_X"][:, 1], s.values["RTK_Y"][:, 1]
    n = min(xs.size, ys.size)
    ref_len = float(np.hypot(np.diff(xs[:n]), np.diff(ys[:n])).sum())
    assert abs(res["path_length_m"] - ref_len) <= 0.01 * ref_len
    assert (tmp_path / "rtk.png").stat().st_size > 1000


def test_nav_sigma_replay_gives_estimated_map(pac_field: Path) -> None:
    curve = SensorCurve.from_csv(FIELD_CURVE)
    poly = parse_polygon(WORKSPACE)
    nav = pac_field / "best_adaptive_acomms_middle_nav.alog"
    est = replay_alog(
        nav, xy_keys=("NAV_X", "NAV_Y"), workspace=poly, curve=curve, sigma_m=None,
        sigma_alog=pac_field / "best_adaptive_acomms_middle_sigma.alog", pass_credit="per-pass",
    )
    sharp = replay_alog(nav, xy_keys=("NAV_X", "NAV_Y"), workspace=poly, curve=curve, sigma_m=0.3, pass_credit="per-pass")
    assert est.samples > 20_000
    # The field mission ended when the vehicle's own map reached a mean confidence of 0.99 (its completion
    # value): the estimated map from its own track and variances says so too.
    assert est.metrics.mean_confidence >= 0.99
    # The logged variances (several m²) change the map: they blur the sonar's nadir gap and the swath edges.
    diff = np.abs(est.coverage.prob_covered_grid - sharp.coverage.prob_covered_grid)
    assert float(diff.max()) > 0.2
    assert float((diff > 0.01).mean()) > 0.01


def test_unparseable_lines_are_skipped_and_counted(tmp_path: Path) -> None:
    alog = tmp_path / "bad.alog"
    lines = ["%% header", "1.0 RTK_X src 60.0", "1.0 RTK_Y src -100.0", "garbage line", "2.0 RTK_X src notanumber",
             "2.0 RTK_Y src -101.0", "3.0 RTK_X src 60.0", "3.0 RTK_Y src nan", "4.0 RTK_X src 60.0", "4.0 RTK_Y src -102.0"]
    alog.write_text("\n".join(lines) + "\n")
    s = read_alog_series(alog, ["RTK_X", "RTK_Y"])
    assert s.skipped == 3
    tr = s.paired("RTK_X", "RTK_Y")
    assert tr.shape == (2, 3)
