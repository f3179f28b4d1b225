"""``fleet up``'s choice of the MAVLink vehicles to simulate and the ``fleet mavsim`` options that serve
their endpoints (no processes, no sockets)."""

from __future__ import annotations

import pytest

from commands.up import mavsim_args, mavsim_vehicles
from fleet.config import Config, load_config
from fleet.errors import ConfigError
from tests.conftest import REPO

MAVLINK = REPO / "configs" / "two_vehicles_mavlink.toml"


def config(*overrides: str) -> Config:
    return load_config(MAVLINK, list(overrides))


def test_vehicles_with_mavsim_true_are_simulated_and_all_mavlink_ones_with_the_flag() -> None:
    assert mavsim_vehicles(config(), all_mavlink=False) == ["auv1", "auv2"]
    cfg = config("vehicles.auv2.mavlink.mavsim=false")
    assert mavsim_vehicles(cfg, all_mavlink=False) == ["auv1"]
    assert mavsim_vehicles(cfg, all_mavlink=True) == ["auv1", "auv2"]
    sim_fleet = load_config(REPO / "configs" / "two_vehicles.toml")
    assert mavsim_vehicles(sim_fleet, all_mavlink=True) == []  # sim-driven vehicles are the simulator's


@pytest.mark.parametrize("endpoint", ["tcp:127.0.0.1:5760", "tcp:localhost:5760", "udpin:0.0.0.0:14550",
                                      "udpout:127.0.0.2:14551"])
def test_a_local_endpoint_can_be_simulated(endpoint: str) -> None:
    cfg = config(f'vehicles.auv1.mavlink.endpoint="{endpoint}"')
    assert "auv1" in mavsim_vehicles(cfg, all_mavlink=False)


def test_a_remote_endpoint_is_a_one_line_error_naming_the_key() -> None:
    cfg = config('vehicles.auv2.mavlink.endpoint="tcp:auv2-computer:5760"')
    with pytest.raises(ConfigError, match=r"vehicles\.auv2\.mavlink\.endpoint 'tcp:auv2-computer:5760' is not on this"):
        mavsim_vehicles(cfg, all_mavlink=False)
    assert mavsim_vehicles(config('vehicles.auv2.mavlink.endpoint="tcp:auv2-computer:5760"',
                                  "vehicles.auv2.mavlink.mavsim=false"), all_mavlink=False) == ["auv1"]


@pytest.mark.parametrize(("endpoint", "link"), [
    ("tcp:127.0.0.1:5770", ["--listen", "tcp:127.0.0.1:5770"]),  # the agent connects: mavsim listens
    ("udpin:0.0.0.0:14550", ["--listen", "none", "--send-to", "udpout:127.0.0.1:14550"]),  # the agent listens
    ("udpout:127.0.0.1:14551", ["--listen", "udpin:127.0.0.1:14551"]),  # the agent sends there
])
def test_mavsim_serves_the_agents_endpoint_with_the_vehicles_ids_origin_and_time_scale(
        endpoint: str, link: list[str]) -> None:
    cfg = config(f'vehicles.auv2.mavlink.endpoint="{endpoint}"', "runtime.time_scale=20.0",
                 "vehicles.auv2.mavlink.origin_lat_deg=42.5", "vehicles.auv2.mavlink.origin_lon_deg=-70.25")
    assert mavsim_args(cfg, "auv2") == ["--vehicle", "auv2", *link, "--time-scale", "20.0", "--system-id", "2",
                                        "--origin", "42.5,-70.25"]
