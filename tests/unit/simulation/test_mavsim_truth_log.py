"""Ground truth of a ``fleet mavsim`` vehicle from its truth log and the recording intervals (no sockets)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fleet.config import load_config
from simulation.mavsim_process import TruthLog
from simulation.mavsim_truth import mavsim_truth, read_truth_log
from simulation.vehicle import TruthState
from tests.conftest import REPO

CONFIG = REPO / "configs" / "single_auv.toml"
# A 60 m x 100 m workspace; the vehicle runs north along east = 80 m at 1 m/s from north = -170 m.
SHORT = ['vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"']


def write_log(path: Path, t_end_s: float, step_s: float = 0.2) -> None:
    log = TruthLog(path)
    k = 0
    while k * step_s <= t_end_s + 1e-9:
        t = k * step_s
        log.write(TruthState(t_s=t, east_m=80.0, north_m=-170.0 + t, depth_m=5.0, yaw_rad=math.pi / 2, speed_mps=1.0,
                             current_east_mps=0.0, current_north_mps=0.0, at_surface=False), boot_s=t)
        k += 1
    log.close()


def test_truth_is_the_true_track_through_the_sensor_curve_while_recording(tmp_path: Path) -> None:
    cfg = load_config(CONFIG, SHORT)
    path = tmp_path / "mavsim_auv1.csv"
    write_log(path, 150.0)
    # Recording from north -160 to -60 (t = 10 .. 110 s): a full swath down the middle of the workspace.
    truth = mavsim_truth(cfg, "auv1", path, [[10.0, 110.0]], t_end_s=120.0)
    assert truth is not None
    assert truth.rows == 751 and truth.bad_rows == 0
    assert truth.path_length_m == pytest.approx(120.0)
    assert (truth.final_east_m, truth.final_north_m) == pytest.approx((80.0, -50.0))
    assert truth.track[0, 0] == 0.0 and truth.track[-1, 0] == pytest.approx(120.0)
    # The field curve reaches ~21 m either side at >= 0.987 but is 0.79 at nadir: most, not all, is covered.
    assert 0.5 < truth.fraction_covered < 1.0 and truth.mean_confidence > 0.8
    none = mavsim_truth(cfg, "auv1", path, [], t_end_s=120.0)
    assert none is not None and none.fraction_covered == 0.0 and none.mean_confidence == pytest.approx(0.5)
    assert none.path_length_m == truth.path_length_m
    # Intervals beyond the log, reversed or not numbers record nothing.
    odd = mavsim_truth(cfg, "auv1", path, [[500.0, 600.0], [50.0, 40.0], [math.nan, 1.0], [1.0]], t_end_s=120.0)
    assert odd is not None and odd.fraction_covered == 0.0


def test_bad_rows_are_counted_and_skipped(tmp_path: Path) -> None:
    path = tmp_path / "mavsim_auv1.csv"
    write_log(path, 2.0)
    with path.open("a") as f:
        f.write("garbage\n2.2,2.2,80.0,nan,5.0,1.57\n1.0,1.0,80.0,-169.0,5.0,1.57\n2.4,2.4,80.0,-167.6,5.0,1.5707\n2.6,2.6,8")
    track = read_truth_log(path)
    assert track.bad_rows == 4 and len(track.t_s) == 12 and track.t_s[-1] == pytest.approx(2.4)
    empty = tmp_path / "empty.csv"
    empty.write_text(TruthLog.HEADER)
    assert mavsim_truth(load_config(CONFIG, SHORT), "auv1", empty, [[0.0, 1.0]], t_end_s=1.0) is None


def test_the_truth_log_makes_its_folder(tmp_path: Path) -> None:
    # fleet mavsim may start before the emulator has made the run folder the log goes into.
    path = tmp_path / "out" / "mavsim_auv1.csv"
    write_log(path, 1.0)
    track = read_truth_log(path)
    assert track.bad_rows == 0 and len(track.t_s) == 6 and path.read_text().startswith(TruthLog.HEADER)
