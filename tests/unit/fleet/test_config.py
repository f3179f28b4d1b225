"""Config loading: defaults, overrides, and one-line errors naming key, value and expectation."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.config import load_config, parse_override
from fleet.errors import ConfigError
from tests.conftest import REPO


def test_every_config_in_configs_loads() -> None:
    files = sorted((REPO / "configs").glob("*.toml"))
    assert files
    for f in files:
        cfg = load_config(f)
        assert cfg.vehicles


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("coverage.levls=64", "coverage.levls is not a known key"),
        ("vehicles.auv1.speed_mps=-1", "vehicles.auv1.speed_mps must be a speed in (0, 5] m/s, got -1.0"),
        ('vehicles.auv1.workspace="0,0:10,0"', "vehicles.auv1.workspace must be a polygon of at least 3 points"),
        ('mission.planner="random"', "mission.planner must be one of 'adaptive', 'zero-error', 'worst-case'"),
        ("coverage.levels=2.5", "coverage.levels must be an integer, got 2.5"),
        ("coverage.w_th=nan", "coverage.w_th must be a finite number"),
        ("noise.gps_sigma_m=0", "noise.gps_sigma_m must be a standard deviation > 0, got 0"),
    ],
)
def test_bad_values_fail_with_one_line_naming_them(override: str, needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(REPO / "configs" / "single_auv.toml", [override])
    msg = str(exc.value)
    assert needle in msg
    assert "\n" not in msg


def test_misspelled_key_in_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[mission]\nseeed = 3\n")
    with pytest.raises(ConfigError, match=r"mission.seeed is not a known key"):
        load_config(p)


def test_overrides_apply_and_parse_as_toml() -> None:
    cfg = load_config(REPO / "configs" / "single_auv.toml", ["coverage.levels=128", "mission.planner=worst-case"])
    assert cfg.coverage.levels == 128
    assert cfg.mission.planner == "worst-case"
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])


def test_non_convex_workspace_rejected() -> None:
    with pytest.raises(ConfigError, match="convex"):
        load_config(None, ['vehicles.auv1.workspace="0,0:10,0:5,2:10,10:0,10"'])


def test_a_team_whose_largest_packet_cannot_fit_the_modem_rate_is_refused_at_load() -> None:
    overrides = [f'vehicles.v{i}.workspace="{i * 300},0:{i * 300 + 200},0:{i * 300 + 200},250:{i * 300},250"'
                 for i in range(18)]  # and auv1, auv2: 20 vehicles
    with pytest.raises(ConfigError, match=r"channel\.rate must be a modem rate whose 3 x 64 B frames hold the largest "
                                          r"packet of 20 vehicles \(\d+ B\): rate 5 or higher, got 1"):
        load_config(REPO / "configs" / "two_vehicles.toml", [*overrides, "channel.rate=1"])
    load_config(REPO / "configs" / "two_vehicles.toml", [*overrides, "channel.rate=5"])  # 8 x 256 B holds it
    load_config(REPO / "configs" / "two_vehicles.toml", [*overrides, "channel.comms=false"])  # nothing is sent


def test_a_config_without_vehicles_is_an_error_not_an_invented_vehicle(tmp_path: Path) -> None:
    f = tmp_path / "empty.toml"
    f.write_text('[mission]\nname = "x"\n')
    with pytest.raises(ConfigError, match=r"has no \[vehicles\] table"):
        load_config(f)
