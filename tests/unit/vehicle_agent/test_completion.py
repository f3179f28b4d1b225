"""Completion legs: the band rule against the Theorem 1 credit, the placement, and the planner's use of them."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import VehicleConfig
from tests.unit.vehicle_agent.test_planner import (
    COVERAGE,
    MODEL,
    RULE,
    SMALL,
    Grid,
    adaptive,
    belief_cov,
    fly,
)
from vehicle_agent.adaptive_planner import AdaptivePlanner
from vehicle_agent.completion import _row_counts, completion_leg, pass_reaches
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.workspace import Workspace

F32 = npt.NDArray[np.float32]


@settings(max_examples=200, deadline=None)
@given(
    delta=st.floats(-30.0, 30.0),
    sigma=st.floats(0.0, 8.0),
    p_old=st.floats(0.0, 0.49),
    eta=st.sampled_from([0.0, 1.0]),
)
def test_a_pass_reaches_a_cell_when_its_credit_there_and_within_eta_is_enough(
    delta: float, sigma: float, p_old: float, eta: float
) -> None:
    need = 1.0 - (1.0 - RULE.p2) / (1.0 - p_old)
    got = bool(pass_reaches(RULE, np.array([delta]), np.array([sigma]), np.array([need]), eta)[0])
    shifts = np.linspace(-eta, eta, 41)
    credits = RULE.credit(delta + shifts, sigma)
    if np.all(np.abs(credits - need) > 1e-4):
        assert got == bool(np.all(credits >= need)), (credits.min(), need)
    if got:  # reaching it: the MAX combination brings the cell to P2
        p_new = 1.0 - (1.0 - p_old) * (1.0 - float(RULE.credit(np.array([delta]), sigma)[0]))
        assert p_new >= RULE.p2 - 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_counts_per_offset_match_the_cells_a_pass_reaches(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, n_rows = 60, 4
    v = rng.uniform(0.0, 60.0, n)
    rows = rng.integers(0, n_rows, n)
    sig = rng.uniform(0.0, 6.0, n_rows)[rows]
    need = 1.0 - (1.0 - RULE.p2) / (1.0 - rng.uniform(0.0, 0.45, n))
    grid0, n_grid = -30.0, 480
    counts = _row_counts(RULE, v, rows, sig, need, grid0, n_grid, n_rows, 1.0, 0.5)
    grid = grid0 + np.arange(n_grid) * RULE.step_m
    for r in range(n_rows):
        sel = rows == r
        brute = [
            int(np.count_nonzero(pass_reaches(RULE, v[sel] - g, sig[sel], need[sel], 1.5))) for g in grid
        ]
        np.testing.assert_array_equal(counts[r], brute)


def _strip_map(strips: list[tuple[float, float]]) -> tuple[AdaptivePlanner, F32]:
    """SMALL's map, covered except the cells whose east (the track frame's v) lies in the strips."""
    planner = adaptive()
    grid = np.ones((120, 80), np.float32)
    east = np.arange(120) + 0.5
    for a, b in strips:
        grid[(east >= a) & (east <= b), :] = 0.0
    return planner, grid


def _plan(planner: AdaptivePlanner, grid: F32, sigma: float) -> tuple[int, int, npt.NDArray[np.float64]]:
    rows = planner._rows
    p = grid.ravel()[rows.flat].astype(np.float64)
    unc = p < 0.5
    plan = completion_leg(
        RULE, rows.v_m, p, unc, rows.row, rows.u_m, np.full(rows.n_rows, sigma), eta_m=1.0, rate=0.1, knot_m=5.0
    )
    assert plan is not None
    assert np.all(np.abs(np.diff(plan.knots_v_m)) <= 0.1 * np.diff(plan.knots_u_m) + 1e-9)
    return plan.n_covered, int(unc.sum()), plan.v_rows_m


def test_one_leg_covers_an_edge_strip_and_a_nadir_gap_twenty_metres_from_it() -> None:
    planner, grid = _strip_map([(0.0, 7.0), (25.0, 29.0)])
    covered, total, v = _plan(planner, grid, 2.0)
    assert covered == total
    # Between the two, with slack on both sides: the leg sits inside both strips' bands.
    assert np.all((v > 7.0 + 1.32) & (v < 25.0 - 1.32))


def test_the_leg_takes_the_middle_of_what_it_must_cover() -> None:
    planner, grid = _strip_map([(40.0, 44.0)])
    covered, total, v = _plan(planner, grid, 1.0)
    assert covered == total
    # Either side of the strip, half way between the band's ends: 40 - v and v - 44 in [1.32 + t + 1, 22.33 - t - 1].
    d = np.where(v > 44.0, v - 44.0 + 2.0, 40.0 - v + 2.0)  # the strip's centre from the leg
    mid = 0.5 * (1.32 + 22.33)
    assert np.all(np.abs(d - mid) < 4.0), d


def test_cells_one_leg_cannot_reach_together_are_left_for_the_next() -> None:
    planner, grid = _strip_map([(0.0, 7.0), (60.0, 64.0)])
    covered, total, _ = _plan(planner, grid, 1.0)
    assert covered == 7 * 80  # the wider strip (7 cells a row) first, none of the other
    assert total == covered + 4 * 80


def test_nothing_reachable_is_no_leg() -> None:
    planner, grid = _strip_map([])
    rows = planner._rows
    p = grid.ravel()[rows.flat].astype(np.float64)
    sig = np.full(rows.n_rows, 1.0)
    assert completion_leg(RULE, rows.v_m, p, p < 0.5, rows.row, rows.u_m, sig, eta_m=1.0, rate=0.1, knot_m=5.0) is None


class StripView:
    """A map whose cells east of ``edge_m`` count only what legs after the first put there.

    It stands for the smoothing after the first surfacing moving the first leg away from the near edge, so
    that its swath no longer reaches it.
    """

    def __init__(self, ws: Workspace, edge_m: float) -> None:
        self.all = CoverageMap(MODEL, ws, COVERAGE)
        self.late = CoverageMap(MODEL, ws, COVERAGE)
        self.strip = (np.arange(ws.shape[0]) + 0.5 < edge_m)[:, None] & np.ones(ws.shape, dtype=bool)
        self.legs = 0

    @property
    def prob_covered_grid(self) -> F32:
        out: F32 = np.where(self.strip, self.late.prob_covered_grid, self.all.prob_covered_grid)
        return out

    def fly(self, leg: object, sigma_m: float) -> object:
        from vehicle_agent.track_frame import Leg

        assert isinstance(leg, Leg)
        end = fly(self.all, leg, sigma_m)
        if self.legs > 0:
            fly(self.late, leg, sigma_m)
        self.legs += 1
        return end


def _survey(planner: AdaptivePlanner, view: StripView, vehicle: VehicleConfig) -> list[int]:
    """Fly every leg with sigma 1 m; the indices of the legs flown."""
    b, cov = belief_cov(vehicle.start_east_m, vehicle.start_north_m, 0.0, 1.0)
    flown: list[int] = []
    for _ in range(30):
        leg = planner.next_leg(b, view, pose_cov=cov)
        if leg is None:
            break
        flown.append(leg.index)
        b = view.fly(leg, 1.0)  # type: ignore[assignment]
    return flown


def _fraction(view: StripView) -> float:
    return float(np.mean(view.prob_covered_grid >= 0.5 - 1e-5))


def test_a_strip_behind_the_frontier_gets_a_completion_leg_and_the_survey_ends_complete() -> None:
    ws = Workspace.from_polygon(SMALL.polygon, 1.0)
    ref = adaptive()
    ref_view = StripView(ws, 0.0)  # nothing moved: the boustrophedon alone completes the map
    n_plain = len(_survey(ref, ref_view, SMALL))
    assert _fraction(ref_view) == 1.0

    planner, view = adaptive(), StripView(ws, 8.0)
    flown = _survey(planner, view, SMALL)
    assert planner.done and flown == list(range(n_plain + 1))
    assert _fraction(view) == 1.0
    # The spacing reported is the boustrophedon's, not the jump back to the strip.
    assert planner.spacing_m == pytest.approx(ref.spacing_m) and planner.spacing_m > 0.0
    last = planner.planned_tracks()[-1]
    assert last.index == n_plain and not last.projected
    u = planner._rows.u_m
    v = planner.frame.leg_offsets(last, u)
    # The strip's cells (centres 0.5 to 7.5 m) lie inside one side of its swath, η inside the band's ends.
    for c in (0.5, 7.5):
        assert np.all((np.abs(c - v) > 1.32 + 1.0) & (np.abs(c - v) < 22.33 - 1.0))


def test_without_completion_legs_the_strip_is_left() -> None:
    ws = Workspace.from_polygon(SMALL.polygon, 1.0)
    planner, view = adaptive(max_completion_legs=0), StripView(ws, 8.0)
    _survey(planner, view, SMALL)
    assert planner.done and _fraction(view) == pytest.approx(1.0 - 8.0 / 120.0, abs=1e-9)


def test_a_completion_leg_is_revised_from_the_map_after_the_surfacing() -> None:
    ws = Workspace.from_polygon(SMALL.polygon, 1.0)
    planner, view = adaptive(), StripView(ws, 8.0)
    b, cov = belief_cov(SMALL.start_east_m, SMALL.start_north_m, 0.0, 1.0)
    legs = 0
    while True:
        leg = planner.next_leg(b, view, pose_cov=cov)
        assert leg is not None
        if planner._completing:
            break
        b = view.fly(leg, 1.0)  # type: ignore[assignment]
        legs += 1
    assert planner.planned_tracks() == planner._legs and leg.index == legs
    # Planned before the surfacing; the smoothed map then shows the strip covered after all: no leg.
    full = Grid(np.ones(ws.shape, np.float32))
    assert planner.revise(b, full, pose_cov=cov) is None
    assert planner.done and planner.current_leg() is None
    assert [t.index for t in planner.planned_tracks()] == list(range(legs))
    assert not math.isnan(planner.spacing_m)
