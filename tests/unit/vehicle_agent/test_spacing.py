"""The spacing rule's helpers: the rate-limited envelope, per-row offsets and per-cell credits."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import CoverageConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.spacing import SpacingRule, lipschitz_envelope

MODEL = SingleReadingModel(SensorCurve.from_csv(FIELD_CURVE), ConfidenceLevels(64, 0.95))
RULE = SpacingRule(MODEL, p2=CoverageConfig().p2, cell_m=1.0)
LEMMA1 = SpacingRule(MODEL, p2=CoverageConfig().p2, cell_m=1.0, credit="lemma1")


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rate=st.floats(0.01, 1.0))
def test_the_envelope_is_the_largest_rate_limited_profile_below_the_bounds(seed: int, rate: float) -> None:
    rng = np.random.default_rng(seed)
    u = np.cumsum(rng.uniform(0.2, 3.0, 40))
    upper = rng.uniform(0.0, 20.0, 40)
    upper[rng.random(40) < 0.3] = np.inf
    upper[0] = 5.0
    w = lipschitz_envelope(u, upper, rate)
    assert np.all(w <= upper + 1e-12)
    assert np.all(np.abs(np.diff(w)) <= rate * np.diff(u) + 1e-9)
    # Maximal: every value is pinned by some bound through the rate (w_i = min_j upper_j + rate |u_i - u_j|).
    brute = np.min(upper[None, :] + rate * np.abs(u[:, None] - u[None, :]), axis=1)
    np.testing.assert_allclose(w, brute)


def test_no_bound_leaves_the_envelope_unbounded() -> None:
    assert np.all(np.isinf(lipschitz_envelope(np.arange(5.0), np.full(5, np.inf), 0.1)))


def test_per_row_offsets_and_their_minimum() -> None:
    rng = np.random.default_rng(3)
    n_rows, per = 5, 60
    v = np.tile(np.arange(per) + 0.5, n_rows)
    p = rng.choice([0.0, 0.3, 1.0], size=v.size)
    p[: per] = 1.0  # the first row is covered: no offset for it
    unc = p < 0.5
    start = np.arange(n_rows + 1) * per
    sig = rng.uniform(0.0, 5.0, n_rows)
    per_row = RULE.offsets(v, p, unc, start, sig)
    assert np.isnan(per_row[0]) and np.all(np.isfinite(per_row[1:]))
    assert RULE.offset(v, p, unc, start, sig) == np.nanmin(per_row)
    mask = np.array([False, False, True, True, False])
    masked = RULE.offsets(v, p, unc, start, sig, row_mask=mask)
    assert np.all(np.isnan(masked[~mask])) and masked[mask].tolist() == per_row[mask].tolist()
    assert RULE.offset(v, np.ones(v.size), np.zeros(v.size, bool), start, sig) is None


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_credits_with_a_sigma_per_cell_match_the_scalar_credit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    delta = rng.uniform(-30.0, 30.0, 50)
    sigma = rng.choice([0.0, 0.4, 1.0, 2.5, 6.0], size=50)
    for rule in (RULE, LEMMA1):
        got = rule.behind_credit_cells(delta, sigma)
        want = np.array([rule.behind_credit(np.array([d]), float(s))[0] for d, s in zip(delta, sigma, strict=True)])
        np.testing.assert_allclose(got, want, atol=1e-12)
        assert np.all(got[delta >= 0.0] == 0.0) and np.all((got >= 0.0) & (got <= 1.0))
