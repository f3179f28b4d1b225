"""The lawnmowers' planning sigma: derived from the mission's rules, an override only when set."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.config import CoverageConfig, EstimatorConfig, NoiseConfig, PlannerConfig, VehicleConfig
from fleet.errors import ConfigError
from tests.conftest import FIELD_CURVE
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.lawnmower import LawnmowerPlanner
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve

MODEL = SingleReadingModel(SensorCurve.from_csv(FIELD_CURVE), ConfidenceLevels(64, 0.95))
NOISE = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06, gps_sigma_m=1.7)
EST = EstimatorConfig(prior_sigma_deg=0.5)
VEHICLE = VehicleConfig()  # 200 m x 250 m, tracks north-south


def worst(**planner: object) -> LawnmowerPlanner:
    return LawnmowerPlanner(
        "worst-case",
        model=MODEL,
        planner_cfg=PlannerConfig(**planner),  # type: ignore[arg-type]
        vehicle_cfg=VEHICLE,
        coverage_cfg=CoverageConfig(),
        noise_cfg=NOISE,
        estimator_cfg=EST,
    )


def test_the_surfacing_bound_is_the_worst_case_when_surfacing_on_demand() -> None:
    lm = worst(surface_every_tracks=0, surface_above_sigma_m=10.0)
    assert (lm.sigma.sigma_m, lm.sigma.source) == (10.0, "surfacing bound")
    assert len(lm.track_offsets_m) == 17  # 12.5 m apart: the Theorem 1 band at 10 m
    # An override is only that.
    over = worst(surface_every_tracks=0, surface_above_sigma_m=10.0, worst_case_sigma_m=5.0)
    assert (over.sigma.sigma_m, over.sigma.source) == (5.0, "override")


def test_without_on_demand_surfacing_the_sigma_is_the_dead_reckoned_one_of_the_lawnmower_itself() -> None:
    lm = worst(surface_every_tracks=1, surface_above_sigma_m=0.0)
    assert lm.sigma.source == "dead reckoning"
    # A fixed point: the legs planned for this sigma never reach more (a fix after every leg), and less
    # would not do: the sigma is what one leg after a surfacing dead-reckons to.
    assert 3.0 < lm.sigma.sigma_m < 8.0
    more = worst(surface_every_tracks=2, surface_above_sigma_m=0.0)
    assert more.sigma.sigma_m > lm.sigma.sigma_m  # two legs between fixes drift further


def test_a_survey_whose_sigma_outgrows_every_spacing_is_refused() -> None:
    # Never a fix: with this AHRS the legs' own drift settles at 14 m (22 legs), below the 15.6 m at which
    # the Theorem 1 band of one pass closes; with a worse one no lawnmower bounds it.
    alone = worst(surface_every_tracks=0, surface_above_sigma_m=0.0)
    assert alone.sigma.source == "dead reckoning" and 12.0 < alone.sigma.sigma_m < 15.6
    with pytest.raises(ConfigError, match="worst_case_sigma_m cannot be derived"):
        LawnmowerPlanner(
            "worst-case",
            model=MODEL,
            planner_cfg=PlannerConfig(surface_every_tracks=0, surface_above_sigma_m=0.0),
            vehicle_cfg=VEHICLE,
            coverage_cfg=CoverageConfig(),
            noise_cfg=NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.2, gps_sigma_m=1.7),
            estimator_cfg=EST,
        )


def test_a_vehicle_without_gps_is_not_bounded_by_surfacing() -> None:
    lm = LawnmowerPlanner(
        "worst-case",
        model=MODEL,
        planner_cfg=PlannerConfig(surface_every_tracks=0, surface_above_sigma_m=10.0),
        vehicle_cfg=VehicleConfig(gps=False),
        coverage_cfg=CoverageConfig(),
        noise_cfg=NOISE,
        estimator_cfg=EST,
    )
    assert lm.sigma.source == "dead reckoning" and lm.sigma.sigma_m > 10.0


class _Map:
    prob_covered_grid = np.zeros((200, 250), np.float32)
    mean_confidence_grid = np.full((200, 250), 0.5, np.float32)


def test_the_lawnmower_surfaces_before_a_leg_whose_sigma_would_pass_the_bound() -> None:
    lm = worst(surface_every_tracks=0, surface_above_sigma_m=10.0)
    start = PoseBelief(0.0, VEHICLE.start_east_m, VEHICLE.start_north_m, -math.pi / 2, np.eye(2))
    first = lm.next_leg(start, _Map(), pose_cov=np.diag([1.0, 1.0, math.radians(0.5) ** 2]))
    assert first is not None and not lm.surfaces_before(0)
    end = PoseBelief(0.0, first.end_east_m, first.end_north_m, first.yaw_rad, np.eye(2) * 81.0)
    calm = lm.next_leg(end, _Map(), pose_cov=np.diag([4.0, 4.0, math.radians(0.5) ** 2]))
    assert calm is not None and not lm.surfaces_before(calm.index)
    lost = lm.next_leg(end, _Map(), pose_cov=np.diag([81.0, 81.0, math.radians(1.0) ** 2]))
    assert lost is not None and lm.surfaces_before(lost.index)
