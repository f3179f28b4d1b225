"""Paper mode's spacing rule: the trial's effective range and tracks from the covered edge."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.config import CoverageConfig, PlannerConfig, VehicleConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.effective_range import EffectiveRange, EffectiveRangeRule, paper_lawnmower_offsets
from vehicle_agent.lawnmower import LawnmowerPlanner
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve

CURVE = SensorCurve.from_csv(FIELD_CURVE)
REFF = EffectiveRange(CURVE, 0.95, 0.25)


def test_the_effective_range_of_the_field_curve() -> None:
    # Without pose error: the farthest offset above 0.95 (22.33 m) on the 0.25 m grid; the nadir plays no part.
    assert REFF(0.0) == 22.25
    sig = np.linspace(0.0, 12.0, 49)
    r = REFF.many(sig)
    assert np.all(np.diff(r) <= 1e-9)  # more sigma, less range
    # The trial's code: no offset passes beyond about 7.1 m (crossing offsets count as 0.5) and it kept its
    # last value, 12.5 m; the trial's logs show 12-13 m there.
    assert REFF.sigma_limit_m == pytest.approx(7.12, abs=0.02)
    assert REFF(8.0) == REFF(20.0) == REFF.saturated_m == 12.5
    # The trial's planner logged 18 m at sigma 4.15, 17 at 4.92 and 5.27, 15 at 6.39 (its 1 m steps, rounded down).
    for s, logged in ((4.15, 18), (4.92, 17), (5.27, 17), (6.39, 15)):
        assert logged <= REFF(s) < logged + 1


def test_paper_lawnmowers_have_the_trials_lanes() -> None:
    # Zero error: 4 tracks 44.5 m apart (the fifth would lie beyond the far edge); beyond the limit: 25 m lanes.
    assert paper_lawnmower_offsets(REFF, 0.0, 200.0, 0.0) == pytest.approx([22.25, 66.75, 111.25, 155.75])
    assert paper_lawnmower_offsets(REFF, 0.0, 200.0, 11.0) == pytest.approx([12.5 + 25.0 * k for k in range(8)])
    model = SingleReadingModel(CURVE, ConfidenceLevels(100, 0.95))
    cov = CoverageConfig(criterion="paper", levels=100)
    lm = LawnmowerPlanner("zero-error", model=model, planner_cfg=PlannerConfig(eta_m=0.0), vehicle_cfg=VehicleConfig(), coverage_cfg=cov)
    assert len(lm.track_offsets_m) == 4


def test_tracks_lie_at_the_effective_range_beyond_the_covered_edge() -> None:
    rule = EffectiveRangeRule(REFF, 0.99)
    v = np.arange(0.0, 100.0) + 0.5
    mean = np.where(v < 30.0, 0.995, 0.6)  # row 0: covered to 30 m
    mean2 = np.full(v.size, 0.6)  # row 1: nothing covered, the near edge counts
    vv = np.concatenate([v, v])
    mm = np.concatenate([mean, mean2])
    start = np.array([0, 100, 200])
    out = rule.offsets(vv, mm, start, np.array([0.0, 1.0]), np.array([3.0, 3.0]), 0.0)
    # The covered edge is the median over rows within 20 m along track: both rows see each other.
    assert out == pytest.approx([15.0 + REFF(3.0)] * 2)
    alone = rule.offsets(v, mean, np.array([0, 100]), np.array([0.0]), np.array([3.0]), 0.0)
    assert alone == pytest.approx([30.0 + REFF(3.0)])
    full = rule.offsets(v, np.full(v.size, 0.995), np.array([0, 100]), np.array([0.0]), np.array([3.0]), 0.0)
    assert np.isnan(full[0])  # nothing left beyond the covered edge


def test_paper_completion_is_the_grid_mean() -> None:
    cfg = CoverageConfig(criterion="paper", completion_value=0.99)
    assert cfg.is_complete(0.5, 0.991) and not cfg.is_complete(1.0, 0.98)
    assert CoverageConfig().is_complete(0.995, 0.6) and not CoverageConfig().is_complete(0.99, 1.0)


def test_the_running_median_is_numpys_median_of_each_window() -> None:
    # The compiled running median against np.median window by window: odd and even windows, ties, and a NaN
    # (which makes every window holding it NaN, as np.median does).
    from vehicle_agent.effective_range import _running_median

    rng = np.random.default_rng(4)
    for trial in range(60):
        n = int(rng.integers(1, 300))
        u = np.sort(rng.random(n) * 250.0)
        x = rng.random(n) * 40.0
        if trial % 3 == 0:
            x = np.round(x)
        if trial % 4 == 0:
            x[int(rng.integers(0, n))] = np.nan
        half = float(rng.random() * 25.0)
        lo = np.searchsorted(u, u - half - 1e-9, side="left")
        hi = np.searchsorted(u, u + half + 1e-9, side="right")
        want = np.array([np.median(x[a:b]) for a, b in zip(lo, hi, strict=True)])
        np.testing.assert_array_equal(_running_median(u, x, half), want)
