"""Survey planners: track geometry, the spacing rule, the lawnmowers, the adaptive planner and its feedback."""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

from fleet.config import CoverageConfig, EstimatorConfig, NoiseConfig, PlannerConfig, VehicleConfig
from tests.conftest import FIELD_CURVE
from vehicle_agent.adaptive_planner import AdaptivePlanner, swath_edge_fit
from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.coverage_map import CoverageMap
from vehicle_agent.lawnmower import LawnmowerPlanner
from vehicle_agent.planner import FEEDBACK_RATE_M_PER_M, make_planner, surfaces_before_leg
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.spacing import SpacingRule, nominal_track_offsets
from vehicle_agent.track_frame import Leg, TrackFrame
from vehicle_agent.uncertainty import (
    cross_track_profile,
    propagate_pose_cov,
    smoothed_cross_track_sigma,
    world_pose_cov,
)
from vehicle_agent.workspace import Workspace

CURVE = SensorCurve.from_csv(FIELD_CURVE)
MODEL = SingleReadingModel(CURVE, ConfidenceLevels(64, 0.95))
COVERAGE = CoverageConfig()
RULE = SpacingRule(MODEL, p2=COVERAGE.p2, cell_m=COVERAGE.cell_m)
QUIET = NoiseConfig(dvl_sigma_mps=1e-9, heading_rw_sigma_deg_per_sqrt_s=1e-9)
SMALL = VehicleConfig(workspace="0,0:120,0:120,80:0,80", start_east_m=-5.0, start_north_m=-5.0)


class Grid:
    """A coverage view over a given P(W >= w_th) grid."""

    def __init__(self, grid: npt.NDArray[np.float32]) -> None:
        self.prob_covered_grid = grid


def adaptive(
    vehicle: VehicleConfig = SMALL, *, noise: NoiseConfig = QUIET, **planner: float
) -> AdaptivePlanner:
    # The paper's rule (P2 everywhere, each pass credited behind itself only) unless a test asks for the
    # single-pass target or the credit of both sides.
    pc = PlannerConfig(
        **{"surface_every_tracks": 0, "single_pass_p2": COVERAGE.p2, "credit_ahead": False, **planner}  # type: ignore[arg-type]
    )
    ws = Workspace.from_polygon(vehicle.polygon, COVERAGE.cell_m)
    return AdaptivePlanner(
        workspace=ws,
        model=MODEL,
        planner_cfg=pc,
        vehicle_cfg=vehicle,
        coverage_cfg=COVERAGE,
        noise_cfg=noise,
        estimator_cfg=EstimatorConfig(),
    )


def belief_cov(
    east: float, north: float, yaw: float, sigma_m: float
) -> tuple[PoseBelief, npt.NDArray[np.float64]]:
    return PoseBelief(0.0, east, north, yaw, np.eye(2) * sigma_m**2), np.diag([sigma_m**2, sigma_m**2, 0.0])


def leg_points(leg: Leg, step_m: float = 1.0) -> npt.NDArray[np.float64]:
    """(k, 2) points every ``step_m`` (about) along a leg's polyline, from its start to its end."""
    pts = np.asarray(leg.waypoints_en_m or ((leg.start_east_m, leg.start_north_m), (leg.end_east_m, leg.end_north_m)))
    out = [pts[0]]
    for a, b in itertools.pairwise(pts):
        n = max(1, round(float(np.hypot(*(b - a))) / step_m))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(out)


def fly(cmap: CoverageMap, leg: Leg, sigma_m: float) -> PoseBelief:
    """Record a leg flown exactly on its polyline with a fixed position sigma; returns the last belief."""
    prev: PoseBelief | None = None
    pts = leg_points(leg)
    for k in range(len(pts)):
        a, b = pts[max(k - 1, 0)], pts[min(k + 1, len(pts) - 1)]
        yaw = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
        bel = PoseBelief(0.0, float(pts[k, 0]), float(pts[k, 1]), yaw, np.eye(2) * sigma_m**2)
        if prev is not None:
            cmap.record_segment(prev, bel)
        prev = bel
    cmap.end_pass()
    assert prev is not None
    return prev


def run_adaptive(
    planner: AdaptivePlanner, vehicle: VehicleConfig, sigma_m: float
) -> tuple[list[float], CoverageMap]:
    """The whole survey with perfect tracking; returns the track offsets and the map."""
    ws = Workspace.from_polygon(vehicle.polygon, COVERAGE.cell_m)
    cmap = CoverageMap(MODEL, ws, COVERAGE)
    b, cov = belief_cov(vehicle.start_east_m, vehicle.start_north_m, 0.0, sigma_m)
    offsets: list[float] = []
    for _ in range(30):
        leg = planner.next_leg(b, cmap, pose_cov=cov)
        if leg is None:
            break
        offsets.append(leg.v_m)
        b = fly(cmap, leg, sigma_m)
    return offsets, cmap


# ---------------------------------------------------------------------------------------------- geometry


def test_rectangle_chord_and_sweep_direction() -> None:
    v = VehicleConfig()  # x 50..250, y -310..-60, start (40, -40), tracks north-south
    f = TrackFrame(v.polygon, 0.0, v.start_east_m, v.start_north_m)
    assert f.along == pytest.approx((0.0, 1.0))
    assert f.normal == pytest.approx((1.0, 0.0))  # the start is west: sweep eastwards
    assert (f.v_min, f.v_max) == pytest.approx((50.0, 250.0))
    assert f.chord(100.0) == pytest.approx((-310.0, -60.0))
    assert f.chord(50.0) == pytest.approx((-310.0, -60.0))
    assert f.chord(251.0) is None
    assert f.u_extent(240.0, 270.0) == pytest.approx((-310.0, -60.0))  # beyond the edge: clamped
    # The start is north of the box: the first leg runs from the north end, i.e. against +u.
    assert f.first_direction == -1
    e, n = f.to_en(-100.0, 120.0)
    assert (e, n) == pytest.approx((120.0, -100.0))
    # Tracks east-west (heading 90): v points away from the start's side (north), u east.
    g = TrackFrame(v.polygon, 90.0, v.start_east_m, v.start_north_m)
    assert g.along == pytest.approx((1.0, 0.0), abs=1e-12)
    _, vv = g.to_uv(100.0, -60.0)
    assert float(vv) == pytest.approx(g.v_min)
    assert g.first_direction == 1  # start at the west end


def test_chord_of_a_convex_trapezoid() -> None:
    poly = ((0.0, 0.0), (100.0, 0.0), (60.0, 80.0), (20.0, 80.0))
    f = TrackFrame(poly, 0.0, -10.0, 0.0)  # u = north, v = east
    assert f.chord(10.0) == pytest.approx((0.0, 40.0))
    assert f.chord(50.0) == pytest.approx((0.0, 80.0))
    assert f.chord(90.0) == pytest.approx((0.0, 20.0))
    assert f.u_extent(0.0, 10.0) == pytest.approx((0.0, 40.0))
    assert f.u_extent(10.0, 30.0) == pytest.approx((0.0, 80.0))  # the vertex (20, 80) lies in the strip
    assert f.u_extent(90.0, 120.0) == pytest.approx((0.0, 20.0))


@settings(max_examples=40, deadline=None)
@given(heading=st.floats(0.0, 359.0), frac=st.floats(0.01, 0.99))
def test_chord_ends_lie_on_the_boundary_of_a_rotated_polygon(heading: float, frac: float) -> None:
    poly = ((0.0, 0.0), (100.0, 10.0), (90.0, 70.0), (30.0, 90.0), (-10.0, 40.0))
    ws = Workspace.from_polygon(poly, 1.0)
    f = TrackFrame(poly, heading, -50.0, -50.0)
    v = f.v_min + frac * (f.v_max - f.v_min)
    chord = f.chord(v)
    assert chord is not None
    u0, u1 = chord
    assert u0 <= u1
    for u, inside in ((u0, True), (u1, True), (0.5 * (u0 + u1), True), (u0 - 0.5, False), (u1 + 0.5, False)):
        e, n = f.to_en(u, v)
        assert bool(ws.contains(np.array(e), np.array(n))) is inside


# ---------------------------------------------------------------------------------------------- spacing rule


def test_field_curve_swath_figures() -> None:
    assert RULE.nadir_gap_m(0.0) == pytest.approx(1.32, abs=0.01)
    assert RULE.reach_m == pytest.approx(22.33, abs=0.01)
    assert RULE.alpha == pytest.approx(0.674, abs=1e-3)
    gaps = [RULE.nadir_gap_m(s) for s in (0.0, 1.0, 3.0, 5.0)]
    assert gaps == sorted(gaps)


@settings(max_examples=60, deadline=None)
@given(delta=st.floats(-40.0, 40.0), sigma=st.floats(0.0, 15.0))
def test_theorem1_credit_is_a_probability_below_lemma1(delta: float, sigma: float) -> None:
    c = float(RULE.credit(np.array([delta]), sigma)[0])
    lemma1 = float(MODEL.threshold_prob(np.array([abs(delta)]), sigma)[0])
    assert 0.0 <= c <= 1.0
    assert c <= lemma1 + 1e-9


def test_vectorised_rows_match_the_per_row_rule() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        n_rows, per = 6, 60
        v = np.tile(np.arange(per) + 0.5, n_rows) + rng.uniform(0, 0.4, n_rows * per).round(2)
        v = np.sort(v.reshape(n_rows, per), axis=1).ravel()
        p = rng.choice([0.0, 0.2, 0.45, 0.9, 1.0], size=v.size)
        p[rng.integers(0, v.size, 3)] = 0.0
        unc = p < 0.5
        start = np.arange(n_rows + 1) * per
        sig = rng.uniform(0.0, 6.0, n_rows)
        rows = np.flatnonzero(np.minimum.reduceat(np.where(unc, v, np.inf), start[:-1]) < np.inf)
        got = RULE._row_offsets(v, p, unc, start, sig, rows)
        want = [
            RULE.row_offset(
                v[start[r] : start[r + 1]], p[start[r] : start[r + 1]], unc[start[r] : start[r + 1]], sig[r]
            )
            for r in rows
        ]
        np.testing.assert_allclose(got, want)


# ---------------------------------------------------------------------------------------------- lawnmowers


def lawnmower(kind: str, **planner: float) -> LawnmowerPlanner:
    return LawnmowerPlanner(
        kind,  # type: ignore[arg-type]
        model=MODEL,
        planner_cfg=PlannerConfig(**planner),  # type: ignore[arg-type]
        vehicle_cfg=VehicleConfig(),
        coverage_cfg=COVERAGE,
    )


def test_zero_error_spacing_on_the_field_curve() -> None:
    zl = lawnmower("zero-error")
    offs = np.array(zl.track_offsets_m)
    spacing = np.diff(offs)
    assert np.all((spacing >= 20.0) & (spacing <= 21.0)), spacing
    assert offs[0] - 50.0 == pytest.approx(21.75)  # frontier cell 50.5 + 22.33 on the 0.25 m grid, less eta
    assert offs[-1] > 250.0  # the last track covers the far edge's cells from outside
    # Legs: alternate, span the box plus the turn margins, start at the north end (nearer the start).
    legs = zl.planned_tracks()
    assert [leg.direction for leg in legs[:3]] == [-1, 1, -1]
    assert legs[0].start_north_m == pytest.approx(-45.0) and legs[0].end_north_m == pytest.approx(-325.0)
    assert legs[0].length_m == pytest.approx(280.0)


def test_worst_case_spacing_is_smaller() -> None:
    zero = np.diff(lawnmower("zero-error").track_offsets_m)
    worst = lawnmower("worst-case", worst_case_sigma_m=5.0).track_offsets_m
    spacing = np.diff(worst)
    assert spacing.max() < zero.min()
    assert 15.0 < spacing.min()
    assert worst[0] < lawnmower("zero-error").track_offsets_m[0]


def test_zero_error_tracks_cover_every_cell_by_lemma1() -> None:
    zl = lawnmower("zero-error")
    v_cells = np.arange(50.0, 250.0) + 0.5
    miss = np.ones_like(v_cells)
    for v in zl.track_offsets_m:
        miss *= 1.0 - MODEL.threshold_prob(np.abs(v_cells - v), 0.0)
    assert np.all(1.0 - miss >= COVERAGE.p2)
    # Each pass's nadir is closed by the next one: behind every track, up to the previous nadir.
    for prev, v in zip(zl.track_offsets_m[:-1], zl.track_offsets_m[1:], strict=True):
        behind = (v_cells > prev - RULE.nadir_gap_m(0.0)) & (v_cells < v - RULE.nadir_gap_m(0.0))
        assert np.all(MODEL.threshold_prob(np.abs(v_cells[behind] - v), 0.0) >= COVERAGE.p2)


def test_nominal_spacing_falls_with_sigma() -> None:
    v_cells = np.arange(0.0, 200.0) + 0.5
    first, spacing = [], []
    for sigma in (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 10.0):
        tracks, profile = nominal_track_offsets(RULE, v_cells, sigma, 1.0)
        assert np.all(profile >= COVERAGE.p2 - 1e-9)
        first.append(tracks[0])
        spacing.append(float(np.median(np.diff(tracks))))
    assert first == sorted(first, reverse=True) and spacing == sorted(spacing, reverse=True)
    assert spacing[0] == pytest.approx(20.0) and spacing[-1] < 13.0


def test_lawnmower_protocol() -> None:
    zl = lawnmower("zero-error")
    b = PoseBelief(0.0, 40.0, -40.0, 0.0, np.eye(2))
    grid = Grid(np.zeros((200, 250), np.float32))
    assert zl.current_leg() is None
    legs = []
    while (leg := zl.next_leg(b, grid)) is not None:
        assert zl.current_leg() == leg
        assert zl.update(b, grid) == leg
        legs.append(leg)
        assert zl.spacing_m == pytest.approx(leg.v_m - (legs[-2].v_m if len(legs) > 1 else 50.0))
    assert legs == zl.planned_tracks()
    assert zl.done and zl.current_leg() is None and zl.next_leg(b, grid) is None


# ---------------------------------------------------------------------------------------------- adaptive


def test_adaptive_matches_zero_error_at_zero_sigma() -> None:
    zero = LawnmowerPlanner(
        "zero-error", model=MODEL, planner_cfg=PlannerConfig(), vehicle_cfg=SMALL, coverage_cfg=COVERAGE
    ).track_offsets_m
    planner = adaptive()
    offsets, cmap = run_adaptive(planner, SMALL, 0.0)
    assert offsets == pytest.approx(list(zero))
    assert planner.done and planner.current_leg() is None
    assert cmap.metrics().fraction_covered == 1.0


def test_adaptive_spacing_shrinks_as_sigma_grows() -> None:
    first, second = [], []
    for sigma in (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0):
        planner = adaptive()
        b, cov = belief_cov(-5.0, -5.0, 0.0, sigma)
        cmap = CoverageMap(MODEL, Workspace.from_polygon(SMALL.polygon, 1.0), COVERAGE)
        leg = planner.next_leg(b, cmap, pose_cov=cov)
        assert leg is not None
        first.append(leg.v_m)
        assert planner.last_sigma_rows_m == pytest.approx(sigma, abs=1e-3)
        b = fly(cmap, leg, sigma)
        assert planner.next_leg(b, cmap, pose_cov=cov) is not None
        second.append(planner.spacing_m)
    assert first == sorted(first, reverse=True) and second == sorted(second, reverse=True)
    assert first[0] > first[-1] + 5.0 and second[0] > second[-1] + 5.0
    # The same rule as the nominal profile with that sigma.
    v_cells = np.arange(0.0, 120.0) + 0.5
    assert second[4] == pytest.approx(float(np.diff(nominal_track_offsets(RULE, v_cells, 3.0, 1.0)[0])[0]))


def test_predicted_sigma_grows_along_the_leg_and_resets_after_surfacing() -> None:
    noise = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06, gps_sigma_m=1.7)
    planner = adaptive(noise=noise, surface_every_tracks=1, surface_duration_s=20.0, gps_fix_interval_s=5.0)
    b, cov = belief_cov(-5.0, -5.0, 0.0, 2.0)
    cov[2, 2] = math.radians(0.5) ** 2
    leg = planner.next_leg(b, Grid(np.zeros((120, 80), np.float32)), pose_cov=cov)
    assert leg is not None
    sig = planner.last_sigma_rows_m  # rows ascending in u (north); this leg runs north
    assert leg.direction == 1 and np.all(np.diff(sig) > 0.0) and sig[0] > 2.0
    cmap = CoverageMap(MODEL, Workspace.from_polygon(SMALL.polygon, 1.0), COVERAGE)
    end = PoseBelief(0.0, leg.end_east_m, leg.end_north_m, leg.yaw_rad, np.eye(2) * 9.0)
    leg2 = planner.next_leg(end, cmap, pose_cov=np.diag([9.0, 9.0, cov[2, 2]]))
    assert leg2 is not None and leg2.direction == -1
    sig2 = planner.last_sigma_rows_m
    # Four GPS fixes of 1.7 m at the surface: sigma 0.85 m at the start of the leg (the north end).
    assert sig2[-1] == pytest.approx(1.7 / 2.0, abs=0.05)
    assert np.all(np.diff(sig2) < 0.0)


def leg_slopes(frame: TrackFrame, leg: Leg) -> npt.NDArray[np.float64]:
    """Slope dv/du of each segment of a leg's polyline (track frame)."""
    if leg.straight:
        return np.zeros(1)
    pts = np.asarray(leg.waypoints_en_m)
    u, v = frame.to_uv(pts[:, 0], pts[:, 1])
    du = np.diff(u)
    keep = np.abs(du) > 1e-6
    return np.diff(v)[keep] / du[keep]


def test_feedback_moves_the_track_at_most_a_tenth_of_a_metre_per_metre() -> None:
    vehicle = VehicleConfig(workspace="0,0:120,0:120,200:0,200", start_east_m=-5.0, start_north_m=-5.0)
    planner = adaptive(vehicle)
    f = planner.frame
    grid = Grid(np.zeros((120, 200), np.float32))
    b, cov = belief_cov(-5.0, -5.0, 0.0, 6.0)
    leg = planner.next_leg(b, grid, pose_cov=cov)
    assert leg is not None and leg.straight  # sigma constant along the leg (no heading error): flat
    v_planned = leg.v_m
    u = np.linspace(-15.0, 215.0, 231)  # along-track samples over the whole leg (north, m)
    # A position fix: sigma drops to 0.1 m, the desired offset grows by several metres.
    prev_off, prev_s = f.leg_offsets(leg, u), 0.0
    for s in (0.0, 3.0, 10.0, 10.0, 25.0, 40.0, 47.5, 80.0, 120.0, 160.0):
        north = leg.start_north_m + s
        b, cov = belief_cov(leg.start_east_m + 0.3, north, leg.yaw_rad, 0.1)
        moved = planner.update(b, grid, pose_cov=cov)
        assert moved is not None and moved.index == leg.index and moved.direction == leg.direction
        assert (moved.start_east_m, moved.start_north_m) == pytest.approx((leg.start_east_m, leg.start_north_m))
        off = f.leg_offsets(moved, u)
        # No row moves by more than the rate times the distance travelled; rows behind do not move.
        assert np.all(np.abs(off - prev_off) <= FEEDBACK_RATE_M_PER_M * (s - prev_s) + 1e-9)
        assert off[u < north] == pytest.approx(prev_off[u < north])
        # The leg ahead starts from the vehicle's point on it and is no steeper than the rate.
        assert np.all(np.abs(leg_slopes(f, moved)) <= FEEDBACK_RATE_M_PER_M + 1e-9)
        assert abs(moved.v_m - planner.spacing_m - f.v_min) < 1e-9
        prev_off, prev_s = off, s
    assert prev_off[-1] > v_planned + 3.0  # the far end moved out by several metres
    assert prev_off.max() <= max(planner.frame.v_max, v_planned)
    assert planner.current_leg() == planner.planned_tracks()[0]
    # The other way: sigma grows, the leg ahead moves back, no faster, and never below the workspace edge.
    b, cov = belief_cov(leg.start_east_m, leg.start_north_m + 170.0, leg.yaw_rad, 12.0)
    back = planner.update(b, grid, pose_cov=cov)
    assert back is not None
    off = f.leg_offsets(back, u)
    ahead = u > leg.start_north_m + 171.0
    assert np.all(off[ahead] < prev_off[ahead])
    assert np.all(off >= prev_off - FEEDBACK_RATE_M_PER_M * 10.0 - 1e-9)
    assert off.min() >= planner.frame.v_min


def test_adaptive_is_done_when_the_map_is_covered() -> None:
    planner = adaptive()
    b, cov = belief_cov(-5.0, -5.0, 0.0, 1.0)
    assert planner.next_leg(b, Grid(np.ones((120, 80), np.float32)), pose_cov=cov) is None
    assert planner.done and planner.next_leg(b, Grid(np.zeros((120, 80), np.float32))) is None
    # A survey flown with sigma 1 m ends with the map complete and the last track past the far edge.
    planner = adaptive()
    offsets, cmap = run_adaptive(planner, SMALL, 1.0)
    assert planner.done and 4 <= len(offsets) <= 8
    assert offsets[-1] > 120.0
    assert cmap.metrics().fraction_covered == 1.0


def test_planned_tracks_project_the_rest_of_the_survey() -> None:
    planner = adaptive(VehicleConfig())
    b, cov = belief_cov(40.0, -40.0, -math.pi / 2, 1.0)
    leg = planner.next_leg(b, Grid(np.zeros((200, 250), np.float32)), pose_cov=cov)
    assert leg is not None
    tracks = planner.planned_tracks()
    assert tracks[0] == leg and all(t.projected for t in tracks[1:])
    assert [t.index for t in tracks] == list(range(len(tracks)))
    assert np.diff([t.v_m for t in tracks])[1:] == pytest.approx(planner.spacing_m * np.ones(len(tracks) - 2))
    assert tracks[-1].v_m - RULE.nadir_gap_m(0.0) >= 250.0 > tracks[-2].v_m - RULE.nadir_gap_m(0.0)


# ---------------------------------------------------------------------------------------------- helpers


def test_covariance_propagation() -> None:
    noise = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06)
    cov = np.diag([0.0, 0.0, 0.01**2])
    for _ in range(100):  # 100 m east in 1 s keyframes
        cov = propagate_pose_cov(cov, 1.0, 0.0, 1.0, noise, 1.0)
    q = math.radians(0.06) ** 2
    # Cross-track (north) variance: heading error over 100 m, the heading walk and the DVL noise.
    expect = 100.0**2 * 0.01**2 + q * sum(k * k for k in range(100)) + 100 * 0.02**2
    assert cov[1, 1] == pytest.approx(expect, rel=1e-9)
    assert cov[0, 0] == pytest.approx(100 * 0.02**2)
    assert cov[2, 2] == pytest.approx(0.01**2 + 100 * q)
    # Body tangent to local frame at yaw 90 deg: body x is north.
    b = PoseBelief(0.0, 0.0, 0.0, math.pi / 2, np.eye(2))
    w = world_pose_cov(b, np.diag([4.0, 1.0, 0.1]), 0.0)
    assert np.diag(w) == pytest.approx([1.0, 4.0, 0.1])
    assert np.diag(world_pose_cov(b, None, 0.2)) == pytest.approx([1.0, 1.0, 0.04])


def test_surfacing_schedule_and_factory() -> None:
    assert [surfaces_before_leg(i, 2) for i in range(5)] == [False, False, True, False, True]
    assert not any(surfaces_before_leg(i, 0) for i in range(5))
    ws = Workspace.from_polygon(SMALL.polygon, 1.0)
    kw = {
        "workspace": ws,
        "model": MODEL,
        "planner_cfg": PlannerConfig(),
        "vehicle_cfg": SMALL,
        "coverage_cfg": COVERAGE,
    }
    assert make_planner("adaptive", **kw).kind == "adaptive"  # type: ignore[arg-type]
    assert make_planner("zero-error", **kw).kind == "zero-error"  # type: ignore[arg-type]
    assert make_planner("worst-case", **kw).kind == "worst-case"  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("spiral", **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- per-row legs

FIELD_NOISE = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06, gps_sigma_m=1.7)
TALL = VehicleConfig(workspace="0,0:120,0:120,250:0,250", start_east_m=-5.0, start_north_m=-5.0)


def fly_predicted(cmap: CoverageMap, planner: AdaptivePlanner, leg: Leg) -> PoseBelief:
    """Record a leg flown exactly on its polyline, each point with the sigma the planner predicted there."""
    f = planner.frame
    rows_u = np.asarray(planner._rows.u_m)
    sig_rows = planner.last_sigma_rows_m
    prev: PoseBelief | None = None
    pts = leg_points(leg)
    for k in range(len(pts)):
        a, b = pts[max(k - 1, 0)], pts[min(k + 1, len(pts) - 1)]
        yaw = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
        u, _ = f.to_uv(pts[k, 0], pts[k, 1])
        sigma = float(np.interp(float(u), rows_u, sig_rows))
        bel = PoseBelief(0.0, float(pts[k, 0]), float(pts[k, 1]), yaw, np.eye(2) * sigma**2)
        if prev is not None:
            cmap.record_segment(prev, bel)
        prev = bel
    cmap.end_pass()
    assert prev is not None
    return prev


def first_leg_with_heading_error(heading_sigma_deg: float = 1.0) -> tuple[AdaptivePlanner, Leg]:
    planner = adaptive(TALL, noise=FIELD_NOISE)
    b, cov = belief_cov(-5.0, -5.0, math.pi / 2, 0.5)
    cov[2, 2] = math.radians(heading_sigma_deg) ** 2
    leg = planner.next_leg(b, Grid(np.zeros((120, 250), np.float32)), pose_cov=cov)
    assert leg is not None
    return planner, leg


def test_a_leg_follows_each_rows_offset_within_the_rate() -> None:
    planner, leg = first_leg_with_heading_error()
    f = planner.frame
    sig = planner.last_sigma_rows_m
    assert leg.direction == 1 and sig[-1] > sig[0] + 3.0  # sigma grows along the leg (north)
    assert not leg.straight
    # Each row's offset is at most v*(row) - eta for the sigma predicted there, and close to it.
    rows = planner._rows
    vstar = RULE.offsets(rows.v_m, np.zeros(rows.v_m.size), np.ones(rows.v_m.size, bool), rows.start, sig)
    off = f.leg_offsets(leg, rows.u_m)
    assert np.all(off <= vstar - 1.0 + 1e-9)
    assert np.max(vstar - 1.0 - off) < 1.0
    # Tilted: the leg is further out where sigma is small (its start) than at its far end.
    assert off[0] > off[-1] + 2.0
    assert np.all(np.abs(leg_slopes(f, leg)) <= FEEDBACK_RATE_M_PER_M + 1e-9)
    # The turn margins are straight, so the run-in and run-out are clean.
    u = np.linspace(-15.0, 0.0, 5)
    assert f.leg_offsets(leg, u) == pytest.approx(np.full(5, off[0]), abs=0.2)


def test_a_survey_of_tilted_legs_flown_with_the_predicted_sigma_covers_the_map() -> None:
    planner = adaptive(TALL, noise=FIELD_NOISE)
    cmap = CoverageMap(MODEL, Workspace.from_polygon(TALL.polygon, 1.0), COVERAGE)
    b, cov = belief_cov(-5.0, -5.0, math.pi / 2, 0.5)
    cov[2, 2] = math.radians(1.0) ** 2
    n_legs, tilted = 0, 0
    for _ in range(20):
        leg = planner.next_leg(b, cmap, pose_cov=cov)
        if leg is None:
            break
        n_legs += 1
        tilted += not leg.straight
        b = fly_predicted(cmap, planner, leg)
        cov = np.diag([0.5**2, 0.5**2, math.radians(1.0) ** 2])  # a fix at every leg end, heading as before
    assert planner.done and 5 <= n_legs <= 9 and tilted >= n_legs - 1
    assert cmap.metrics().fraction_covered == 1.0


@settings(max_examples=25, deadline=None)
@given(sigma=st.floats(0.3, 6.0), offset=st.floats(20.0, 40.0))
def test_the_swath_edge_gives_the_offset_and_sigma_the_map_has_a_pass_at(sigma: float, offset: float) -> None:
    ws = Workspace.from_polygon(SMALL.polygon, 1.0)
    cmap = CoverageMap(MODEL, ws, COVERAGE)
    frame = TrackFrame(SMALL.polygon, 0.0, SMALL.start_east_m, SMALL.start_north_m)
    fly(cmap, frame.make_leg(0, offset, 1, -20.0, 100.0), sigma)
    rows = adaptive()._rows
    p = np.asarray(cmap.prob_covered_grid).ravel()[rows.flat].astype(np.float64)
    edge, sig, ok, resolved = swath_edge_fit(rows.v_m, p, rows.start, np.full(rows.n_rows, np.inf), 0.5)
    assert np.all(ok) and np.all(resolved)
    np.testing.assert_allclose(edge - RULE.reach_m, offset, atol=0.03 + 0.02 * sigma)
    np.testing.assert_allclose(sig, sigma, rtol=0.08, atol=0.03)


def test_after_smoothing_the_next_leg_is_revised_outwards() -> None:
    planner = adaptive(TALL, noise=FIELD_NOISE, surface_every_tracks=1, surface_duration_s=20.0)
    ws = Workspace.from_polygon(TALL.polygon, 1.0)
    b, cov = belief_cov(-5.0, -5.0, math.pi / 2, 0.5)
    cov[2, 2] = math.radians(1.0) ** 2
    leg0 = planner.next_leg(b, Grid(np.zeros((120, 250), np.float32)), pose_cov=cov)
    assert leg0 is not None
    dr_map = CoverageMap(MODEL, ws, COVERAGE)
    end = fly_predicted(dr_map, planner, leg0)  # dead-reckoned: sigma up to several metres at the far end
    end_cov = np.diag([36.0, 36.0, math.radians(1.5) ** 2])
    leg1 = planner.next_leg(end, dr_map, pose_cov=end_cov)
    assert leg1 is not None and leg1.direction == -1
    f, rows = planner.frame, planner._rows
    planned = f.leg_offsets(leg1, rows.u_m)
    # The fixes at the surface: the smoother recomputes the map with about 1 m along the whole leg.
    smooth_map = CoverageMap(MODEL, ws, COVERAGE)
    fly(smooth_map, leg0, 0.9)
    fix_cov = np.diag([0.85**2, 0.85**2, math.radians(0.8) ** 2])
    revised = planner.revise(end, smooth_map, pose_cov=fix_cov)
    assert revised is not None and revised.index == 1 and planner.planned_tracks()[1] == revised
    booked = planner._last
    assert booked is not None
    assert booked.sigma_used_m == pytest.approx(np.full(rows.n_rows, 0.9), abs=0.1)
    assert booked.v_used_m == pytest.approx(f.leg_offsets(leg0, rows.u_m), abs=0.1)
    new = f.leg_offsets(revised, rows.u_m)
    assert np.all(new >= planned - 1e-9)
    assert new[-1] > planned[-1] + 2.0  # where leg 0 was most uncertain (its far end, leg 1's start)
    # Once the leg has started the booking is frozen: a later map does not change it.
    planner.update(PoseBelief(0.0, revised.start_east_m, revised.start_north_m, revised.yaw_rad, np.eye(2)), dr_map)
    assert planner.revise(end, dr_map, pose_cov=fix_cov) == planner.current_leg()
    assert booked.sigma_used_m == pytest.approx(np.full(rows.n_rows, 0.9), abs=0.1)


def test_a_revision_that_finds_nothing_left_ends_the_survey_without_the_leg() -> None:
    planner = adaptive()
    b, cov = belief_cov(-5.0, -5.0, 0.0, 1.0)
    leg = planner.next_leg(b, Grid(np.zeros((120, 80), np.float32)), pose_cov=cov)
    assert leg is not None and planner.planned_tracks()[0] == leg
    assert planner.revise(b, Grid(np.ones((120, 80), np.float32)), pose_cov=cov) is None
    assert planner.done and planner.current_leg() is None and planner.planned_tracks() == []


def test_smoothed_sigma_is_about_the_fix_sigma_along_the_whole_leg() -> None:
    cov = np.diag([0.85**2, 0.85**2, math.radians(1.5) ** 2])
    ss, smooth = smoothed_cross_track_sigma(cov, math.pi / 2, 310.0, 1.0, FIELD_NOISE, 1.0, 1.7**2 / 4, 20.0)
    s2, forward = cross_track_profile(cov, math.pi / 2, 310.0, 1.0, FIELD_NOISE, 1.0)
    assert ss == pytest.approx(s2)
    assert np.all(smooth <= forward + 1e-9)
    assert forward[-1] > 8.0 and smooth.max() < 1.2 and smooth[0] == pytest.approx(0.85, abs=0.01)


# ---------------------------------------------------------------------------------------------- single-pass cells


def _first_three_legs(single_pass_p2: float, sigma: float) -> list[float]:
    """Offsets of the first three legs at a constant sigma, each flown exactly on its plan."""
    planner = adaptive(single_pass_p2=single_pass_p2)
    cmap = CoverageMap(MODEL, Workspace.from_polygon(SMALL.polygon, 1.0), COVERAGE)
    b, cov = belief_cov(-5.0, -5.0, 0.0, sigma)
    out = []
    for _ in range(3):
        leg = planner.next_leg(b, cmap, pose_cov=cov)
        assert leg is not None and leg.straight
        out.append(leg.v_m)
        b = fly(cmap, leg, sigma)
    return out


@pytest.mark.parametrize("sigma", [1.0, 3.0])
def test_cells_only_one_pass_covers_are_planned_at_the_single_pass_p2(sigma: float) -> None:
    paper = _first_three_legs(COVERAGE.p2, sigma)
    single = _first_three_legs(0.9, sigma)
    # Theorem 1 credit 2Φ(d/σ) − 1 >= P: the margin from the swath's edge is σ Φ⁻¹((1 + P)/2).
    shift = sigma * (float(ndtri(0.95)) - float(ndtri(0.75)))
    # Leg 0: the near edge (x = 0) is covered by it alone, so it moves in by the extra margin.
    assert single[0] == pytest.approx(paper[0] - shift, abs=RULE.step_m)
    assert RULE.credit(np.array([single[0] - 0.5]), sigma)[0] >= 0.9  # the edge cell
    # Leg 1: leg 0's nadir band is covered by it alone (leg 0 leaves it below P2 and nothing comes before
    # it); with leg 0's own credit behind it (MAX rule), every cell of the band reaches 0.9.
    band = single[0] + np.arange(-RULE.nadir_gap_m(sigma), RULE.nadir_gap_m(sigma), 0.25)
    own = RULE.behind_credit(band - single[0], sigma)
    assert np.all(1.0 - (1.0 - own) * (1.0 - RULE.credit(band - single[1], sigma)) >= 0.9)
    assert single[1] - single[0] < paper[1] - paper[0] - shift + RULE.step_m
    # Leg 2 onwards: leg 1's nadir is also inside leg 0's swath, and the paper's spacing comes back.
    assert single[2] - single[1] == pytest.approx(paper[2] - paper[1], abs=RULE.step_m)


def test_the_single_pass_target_widens_the_nadir_band_a_pass_leaves_to_the_next() -> None:
    for sigma in (0.5, 2.0, 5.0):
        assert RULE.nadir_gap_m(sigma, 0.9) == pytest.approx(RULE.nadir_gap_m(0.0) + sigma * float(ndtri(0.95)))
        assert RULE.nadir_gap_m(sigma, 0.3) == RULE.nadir_gap_m(sigma)  # never below P2


def _survey_of_width(width_m: int, sigma: float, *, end_rule: bool) -> tuple[list[float], CoverageMap]:
    vehicle = VehicleConfig(workspace=f"0,0:{width_m},0:{width_m},80:0,80", start_east_m=-5.0, start_north_m=-5.0)
    planner = adaptive(vehicle, single_pass_p2=0.9)
    if not end_rule:
        planner._only_last_nadir_left = lambda *_: False  # type: ignore[method-assign]
    return run_adaptive(planner, vehicle, sigma)


def test_the_survey_ends_when_only_the_last_legs_nadir_band_is_left_and_the_map_has_it() -> None:
    saved = 0
    for width, sigma in itertools.product((100, 109, 112, 118, 127), (2.0, 4.0)):
        with_rule, cmap = _survey_of_width(width, sigma, end_rule=True)
        without, _ = _survey_of_width(width, sigma, end_rule=False)
        assert len(with_rule) <= len(without)
        saved += len(with_rule) < len(without)
        # Every cell still at P2, and the cells the last legs' planning credit left at 0.9 by the map.
        p = np.asarray(cmap.prob_covered_grid)
        assert cmap.metrics().fraction_covered == 1.0
        if len(with_rule) < len(without):
            last = with_rule[-1]
            x = np.arange(width) + 0.5
            strip = x >= last - RULE.nadir_gap_m(sigma) - RULE.cell_m
            assert np.all(p[strip] >= 0.9 - 1e-6)
            assert last > width - RULE.nadir_gap_m(sigma) - RULE.reach_m  # the last leg is at the far edge
    assert saved >= 5  # one leg fewer in half the cases (the cells one nadir gap from the edge)


# ---------------------------------------------------------------------------------------------- surfacing on demand


def test_surfaces_before_a_leg_whose_predicted_sigma_exceeds_the_bound() -> None:
    noise = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06, gps_sigma_m=1.7)
    grid = Grid(np.zeros((120, 80), np.float32))
    outcomes = {}
    for bound in (0.0, 5.5, 9.0):
        planner = adaptive(noise=noise, surface_above_sigma_m=bound)
        b, cov = belief_cov(-5.0, -5.0, 0.0, 2.0)
        cov[2, 2] = math.radians(0.5) ** 2
        leg = planner.next_leg(b, grid, pose_cov=cov)
        assert leg is not None and not planner.surfaces_before(0)  # never before the first leg
        # At its end: 5 m and 1.5 degrees; without fixes the next leg would end above 5.5 m, below 9 m.
        end = PoseBelief(0.0, leg.end_east_m, leg.end_north_m, leg.yaw_rad, np.eye(2) * 25.0)
        end_cov = np.diag([25.0, 25.0, math.radians(1.5) ** 2])
        leg2 = planner.next_leg(end, grid, pose_cov=end_cov)
        assert leg2 is not None
        outcomes[bound] = (planner.surfaces_before(1), planner.last_sigma_rows_m.copy())
    assert outcomes[5.5][0] and not outcomes[0.0][0] and not outcomes[9.0][0]
    # Planned with the fixes of the surfacing: the leg starts at the fixes' sigma, not at 5 m.
    assert outcomes[5.5][1].min() < 1.5 < 5.0 <= outcomes[0.0][1].min()
    assert outcomes[9.0][1].max() > 5.5


WIDE = VehicleConfig(workspace="0,0:200,0:200,60:0,60", start_east_m=-5.0, start_north_m=-5.0)


def test_crediting_both_sides_pairs_the_legs_and_still_covers_every_cell() -> None:
    # sigma 0: behind-only credit gives the zero-error lawnmower's 20 m spacing; crediting the far side of
    # flown legs keeps every other leg where the previous one's far side covers its nadir, and jumps a
    # whole swath after it. Within one swath of the far edge, cells are planned from behind as before.
    behind, _ = run_adaptive(adaptive(WIDE), WIDE, 0.0)
    both, cmap = run_adaptive(adaptive(WIDE, credit_ahead=True), WIDE, 0.0)
    assert len(both) < len(behind) - 1, (both, behind)
    steps = np.diff(both)
    assert np.any(steps > 40.0) and np.any(steps < 22.0)  # pairs 20 m apart, a swath between pairs
    assert cmap.metrics().fraction_covered == 1.0


def test_lawnmowers_in_pairs_cover_every_cell_with_fewer_tracks() -> None:
    # With planner.credit_ahead the lawnmowers use the adaptive planner's rule at their one sigma: passes in
    # pairs. Checked independently of the planning profile: every cell reaches P2 by the MAX combination of
    # every track's two-sided Theorem 1 credit.
    pairs_rule = SpacingRule(MODEL, p2=COVERAGE.p2, cell_m=COVERAGE.cell_m, objective="frontier")
    v_cells = np.arange(0.0, 200.0) + 0.5
    for sigma in (0.0, 2.0, 5.0, 10.0):
        pairs, _ = nominal_track_offsets(pairs_rule, v_cells, sigma, 1.0)
        behind, _ = nominal_track_offsets(RULE, v_cells, sigma, 1.0)
        assert len(pairs) < len(behind) - 1, (sigma, pairs, behind)
        p = np.zeros_like(v_cells)
        for v in pairs:
            p = 1.0 - (1.0 - p) * (1.0 - RULE.credit(v_cells - v, sigma))
        assert np.all(p >= COVERAGE.p2 - 1e-9), (sigma, v_cells[p < COVERAGE.p2])


def test_adaptive_in_pairs_matches_the_zero_error_lawnmower_in_pairs_at_zero_sigma() -> None:
    zero = LawnmowerPlanner(
        "zero-error",
        model=MODEL,
        planner_cfg=PlannerConfig(credit_ahead=True),
        vehicle_cfg=WIDE,
        coverage_cfg=COVERAGE,
    ).track_offsets_m
    both, _ = run_adaptive(adaptive(WIDE, credit_ahead=True), WIDE, 0.0)
    assert both == pytest.approx(list(zero))
