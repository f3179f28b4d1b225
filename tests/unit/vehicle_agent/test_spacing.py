"""The spacing rule's helpers: the rate-limited envelope, per-row offsets and per-cell credits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import CoverageConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.planning_kernels import feasible_candidates, nadir_open, window_bounds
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


# ------------------------------------------------------------------ the compiled search against its array form

Arr = np.ndarray


def _feasible_reference(cand: Arr, vc: Arr, sel: Arr, t: Arr, gap_req: Arr, intervals: list[tuple[float, float]]) -> Arr:
    """The (r, k, m) array expressions the compiled search replaced (``SpacingRule._row_offsets``)."""
    delta = cand[:, :, None] - vc[:, None, :]
    required = (delta >= gap_req[:, None, :] - 1e-9) & sel[:, None, :]
    reach = np.zeros(delta.shape, dtype=bool)
    for a, b in intervals:
        reach |= (delta >= a + t[:, None, :] - 1e-9) & (delta <= b - t[:, None, :] + 1e-9)
    return ~np.any(required & ~reach, axis=2)


def _nadir_open_reference(cand: Arr, v: Arr, still: Arr, gap: Arr) -> Arr:
    delta = np.abs(cand[:, :, None] - v[:, None, :])
    return np.any(still[:, None, :] & (delta < gap[:, None, None] - 1e-9), axis=2)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_compiled_spacing_search_equals_its_array_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r, k, m = int(rng.integers(1, 8)), int(rng.integers(1, 90)), int(rng.integers(1, 50))
    # Offsets and cells on decimetre grids, so that many comparisons sit on an interval's edge up to rounding,
    # where the 1e-9 slack decides.
    cand = np.sort(rng.integers(0, 400, (r, k)) * 0.1, axis=1)
    vc = np.sort(rng.integers(0, 100, (r, m)) * 0.3, axis=1)
    sel = rng.random((r, m)) < 0.7
    t = rng.choice([0.0, 0.1, 0.7, 3.3], (r, m))
    gap_req = rng.choice([0.0, 0.7, 2.1, 3.9], (r, m))
    intervals = [(0.3, 20.1), (30.1, 34.3)] if rng.random() < 0.7 else [*RULE.intervals, (30.0, 34.0)]
    lo = np.array([a for a, _ in intervals])
    hi = np.array([b for _, b in intervals])
    j = rng.integers(0, k, (r, m))
    d = np.take_along_axis(cand, j, axis=1) - vc
    q = rng.integers(0, lo.size, (r, m))
    # Put half the cells' margins within rounding of an edge for some candidate, where the 1e-9 slack decides.
    jitter = rng.choice([-1e-12, 0.0, 1e-12], (r, m))
    edge = np.where(rng.random((r, m)) < 0.5, d - lo[q], hi[q] - d) + jitter
    t = np.where((rng.random((r, m)) < 0.5) & (edge >= 0.0) & np.isfinite(edge), edge, t)
    gap_req = np.where(rng.random((r, m)) < 0.2, d + jitter, gap_req)
    got = np.empty((r, k), dtype=bool)
    feasible_candidates(cand, vc, sel, t, gap_req, lo, hi, got)
    np.testing.assert_array_equal(got, _feasible_reference(cand, vc, sel, t, gap_req, intervals))
    gap = rng.choice([0.0, 0.7, 2.1], r)
    got_open = np.empty((r, k), dtype=bool)
    nadir_open(cand, vc, sel, gap, got_open)
    np.testing.assert_array_equal(got_open, _nadir_open_reference(cand, vc, sel, gap))


def test_nadir_gaps_at_once_equal_the_cached_gap_of_each_sigma() -> None:
    sig = np.concatenate([np.linspace(0.0, 40.0, 801), [0.0004, 1.0001, 3.3333333, np.nan]])
    for rule in (RULE, LEMMA1):
        for p in (None, 0.5, 0.9, 0.99):
            got = rule.nadir_gaps_m(sig, p)
            want = [rule.nadir_gap_m(float(s), p) if np.isfinite(s) else np.nan for s in sig]
            np.testing.assert_array_equal(got, want)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_compiled_vertex_windows_equal_the_loop_they_replaced(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ur = np.cumsum(rng.choice([0.5, 1.0, 2.5], int(rng.integers(1, 80))))
    up = rng.uniform(0.0, 30.0, ur.size).round(1)
    lo = np.where(rng.random(ur.size) < 0.5, -np.inf, rng.uniform(0.0, 30.0, ur.size).round(1))
    # Vertices at least as far apart as the rows (as the planner's 5 m over 1 m rows), so no window is empty.
    n_knots = max(2, int(np.ceil((ur[-1] - ur[0]) / rng.uniform(2.5, 10.0))) + 1)
    ku = np.linspace(ur[0], ur[-1], n_knots) if ur[-1] > ur[0] else np.array([ur[0]] * 2)
    want = np.empty(ku.size)
    for j in range(ku.size):
        a, b = ku[max(j - 1, 0)] - 1e-9, ku[min(j + 1, ku.size - 1)] + 1e-9
        i0, i1 = np.searchsorted(ur, a, side="left"), np.searchsorted(ur, b, side="right")
        want[j] = max(float(up[i0:i1].min()), float(lo[i0:i1].max()))
    got = np.empty(ku.size)
    window_bounds(ur, up, lo, ku, got)
    np.testing.assert_array_equal(got, want)


def test_a_vertex_window_without_a_row_is_refused() -> None:
    with pytest.raises(ValueError, match="no row within its window"):
        window_bounds(np.array([0.0, 10.0]), np.zeros(2), np.zeros(2), np.linspace(0.0, 10.0, 11), np.empty(11))
