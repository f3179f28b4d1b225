"""Lemma 1 against Monte Carlo, the table against the exact form, and MAX against sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import FIELD_CURVE
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve

LEVELS = ConfidenceLevels(64, 0.95)
CURVES = {
    "field": SensorCurve.from_csv(FIELD_CURVE),
    "mud": SensorCurve.preset("mud"),
    "cobble": SensorCurve.preset("cobble"),
}


def _sample_cross_track(rng: np.random.Generator, cell: np.ndarray, mean: np.ndarray, cov: np.ndarray, yaw: float, n: int) -> np.ndarray:
    """Cross-track range of a cell seen from n poses sampled from N(mean, cov) at this yaw."""
    p = rng.multivariate_normal(mean, cov, size=n)
    normal = np.array([-math.sin(yaw), math.cos(yaw)])
    return (cell[None, :] - p) @ normal


@pytest.mark.parametrize("curve_name", sorted(CURVES))
@pytest.mark.parametrize(
    ("sx", "sy", "rho", "yaw_deg"), [(0.5, 0.5, 0.0, 0.0), (1.0, 3.0, 0.4, 30.0), (5.0, 2.0, -0.6, 110.0), (8.0, 8.0, 0.2, 225.0)]
)
def test_lemma1_matches_monte_carlo(curve_name: str, sx: float, sy: float, rho: float, yaw_deg: float) -> None:
    rng = np.random.default_rng(7)
    curve = CURVES[curve_name]
    model = SingleReadingModel(curve, LEVELS)
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    yaw = math.radians(yaw_deg)
    normal = np.array([-math.sin(yaw), math.cos(yaw)])
    sigma = math.sqrt(normal @ cov @ normal)
    for offset in (0.0, 1.0, 6.0, 15.0, 21.5, 25.0):
        cell = offset * normal + np.array([3.0, -2.0])
        y = _sample_cross_track(rng, cell, np.zeros(2), cov, yaw, 100_000)
        w = curve(y)
        mc = (w[:, None] >= LEVELS.w[None, :]).mean(axis=0)
        mu = float(normal @ cell)
        exact = model.exact([mu], sigma)[0]
        table = model.lookup([mu], sigma)[0]
        assert np.max(np.abs(exact - mc)) < 0.01, (offset, np.max(np.abs(exact - mc)))
        assert np.max(np.abs(table - mc)) < 0.01, (offset, np.max(np.abs(table - mc)))


@pytest.mark.parametrize("sigma", [0.06, 0.3, 1.0, 2.7, 6.0, 17.0])
def test_table_close_to_exact(sigma: float) -> None:
    model = SingleReadingModel(CURVES["field"], LEVELS)
    mu = np.random.default_rng(1).uniform(-60, 60, 20_000)
    err = np.abs(model.lookup(mu, sigma) - model.exact(mu, sigma))
    assert err.max() < 2e-3
    assert err.mean() < 2e-4


def test_max_of_two_readings_matches_sampling() -> None:
    rng = np.random.default_rng(3)
    curve = CURVES["field"]
    model = SingleReadingModel(curve, LEVELS)
    n = 200_000
    # Two passes seeing the same cell from either side with independent errors.
    y1 = rng.normal(20.0, 2.0, n)
    y2 = rng.normal(-4.0, 3.0, n)
    w = np.maximum(curve(y1), curve(y2))
    mc = (w[:, None] >= LEVELS.w[None, :]).mean(axis=0)
    g1 = model.exact([20.0], 2.0)[0]
    g2 = model.exact([-4.0], 3.0)[0]
    combined = 1.0 - (1.0 - g1) * (1.0 - g2)
    assert np.max(np.abs(combined - mc)) < 0.01


@settings(max_examples=60, deadline=None)
@given(mu=st.floats(-80, 80), sigma=st.floats(0.0, 40.0))
def test_probabilities_in_unit_interval_and_monotone(mu: float, sigma: float) -> None:
    model = SingleReadingModel(CURVES["field"], LEVELS)
    for g in (model.exact([mu], sigma)[0], model.lookup([mu], sigma)[0]):
        assert np.all(g >= 0.0) and np.all(g <= 1.0 + 1e-6)
        assert np.all(np.diff(g) <= 1e-6), "P(W >= w) must not increase with w"


def test_level_set_of_field_curve() -> None:
    curve = CURVES["field"]
    (a, b), = curve.level_set(0.95)
    assert 1.2 < a < 1.4 and 22.2 < b < 22.4
    # At a high level the dip at 6 m splits the level set.
    assert len(curve.level_set(0.995)) >= 2


def test_levels_hold_threshold_and_mean() -> None:
    lv = ConfidenceLevels(64, 0.95)
    assert lv.w[lv.th_index] == 0.95
    assert lv.mean(np.zeros(64)) == pytest.approx(0.5)
    assert lv.mean(np.ones(64)) == pytest.approx(1.0)
