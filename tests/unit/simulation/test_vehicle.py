"""Tests of the vehicle simulator: dynamics, sensor noise statistics and dead-reckoning consistency."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import CurrentConfig, NoiseConfig, VehicleConfig
from simulation.vehicle import HelmCommand, VehicleSimulator
from vehicle_agent.beliefs import SensorFrame, heading_from_yaw, wrap_angle, yaw_from_heading

VEHICLE = VehicleConfig()
NOISE = NoiseConfig()
CURRENT = CurrentConfig()


def make_sim(
    seed: int = 1,
    *,
    vehicle: VehicleConfig = VEHICLE,
    noise: NoiseConfig = NOISE,
    current: CurrentConfig = CURRENT,
    gps_fix_interval_s: float = 5.0,
    **kwargs: float,
) -> VehicleSimulator:
    return VehicleSimulator(
        vehicle, noise, current, gps_fix_interval_s, np.random.default_rng(seed), **kwargs
    )


def run(sim: VehicleSimulator, cmds: list[HelmCommand], dt_s: float = 1.0) -> list[SensorFrame]:
    return [sim.step(dt_s, c) for c in cmds]


def zigzag(n: int, *, surface: bool = False, period: int = 40) -> list[HelmCommand]:
    """Commands that alternate between two yaws, so the vehicle keeps turning."""
    return [
        HelmCommand(yaw_rad=0.3 if (k // period) % 2 else 2.0, speed_mps=1.0, surface=surface)
        for k in range(n)
    ]


# ---------------------------------------------------------------------------------------------- determinism


def test_same_seed_gives_identical_frames_and_truth() -> None:
    cmds = zigzag(300)
    a, b = make_sim(7), make_sim(7)
    assert run(a, cmds) == run(b, cmds)
    assert a.truth_track == b.truth_track
    assert a.truth == b.truth


def test_different_seed_gives_different_frames() -> None:
    cmds = zigzag(50)
    fa, fb = run(make_sim(7), cmds), run(make_sim(8), cmds)
    assert all(x.dvl_body_mps != y.dvl_body_mps for x, y in zip(fa, fb, strict=True))


def test_truth_track_has_one_entry_per_step_end() -> None:
    sim = make_sim(3, t0_s=100.0)
    start = sim.truth
    assert start.t_s == 100.0
    assert (start.east_m, start.north_m) == (VEHICLE.start_east_m, VEHICLE.start_north_m)
    assert start.yaw_rad == pytest.approx(yaw_from_heading(math.radians(VEHICLE.start_heading_deg)))
    frames = run(sim, zigzag(10), dt_s=0.5)
    assert len(sim.truth_track) == 10
    assert [t for t, *_ in sim.truth_track] == pytest.approx([f.t_s for f in frames])
    assert frames[-1].t_s == pytest.approx(105.0)
    assert sim.truth_track[-1] == (sim.truth.t_s, sim.truth.east_m, sim.truth.north_m, sim.truth.yaw_rad)


# ---------------------------------------------------------------------------------------------- dynamics


def test_turn_rate_is_limited_and_the_heading_converges() -> None:
    sim = make_sim(1, start_speed_mps=1.0)
    yaw0 = sim.truth.yaw_rad
    target = wrap_angle(yaw0 + math.radians(170.0))
    dt = 0.1
    yaws = [yaw0]
    for _ in range(400):
        sim.step(dt, HelmCommand(target, 1.0, surface=False))
        yaws.append(sim.truth.yaw_rad)
    rates = np.abs([wrap_angle(b - a) for a, b in itertools.pairwise(yaws)]) / dt
    max_rate = math.radians(VEHICLE.max_turn_rate_dps)
    assert rates.max() <= max_rate + 1e-9
    assert rates[:50] == pytest.approx(max_rate)  # far from the target the controller saturates
    assert abs(wrap_angle(yaws[-1] - target)) < 1e-3


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    yaws=st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=20),
    dt=st.floats(0.05, 5.0),
)
def test_turn_rate_limit_holds_for_any_commands(seed: int, yaws: list[float], dt: float) -> None:
    sim = make_sim(seed)
    max_step = math.radians(VEHICLE.max_turn_rate_dps) * dt
    for yaw in yaws:
        before = sim.truth.yaw_rad
        sim.step(dt, HelmCommand(yaw, 1.0, surface=False))
        assert abs(wrap_angle(sim.truth.yaw_rad - before)) <= max_step + 1e-9


def test_speed_converges_to_the_command() -> None:
    sim = make_sim(1)
    assert sim.truth.speed_mps == 0.0
    speeds = []
    for _ in range(30):
        sim.step(1.0, HelmCommand(0.0, 1.2, surface=False))
        speeds.append(sim.truth.speed_mps)
    assert speeds[2] == pytest.approx(1.2 * (1.0 - math.exp(-3.0 / 3.0)), rel=1e-6)  # 3 s time constant
    assert np.all(np.diff(speeds) > 0)
    assert speeds[-1] == pytest.approx(1.2, abs=1e-3)
    for _ in range(30):
        sim.step(1.0, HelmCommand(0.0, 0.5, surface=False))
    assert sim.truth.speed_mps == pytest.approx(0.5, abs=1e-3)


def test_velocity_over_ground_is_water_velocity_plus_current() -> None:
    # No current noise, so the current is its mean at every instant.
    current = CurrentConfig(mean_east_mps=0.3, mean_north_mps=-0.2, sigma_mps=0.0, tau_s=100.0)
    sim = make_sim(2, current=current, start_speed_mps=1.0)
    yaw = sim.truth.yaw_rad
    before = sim.truth
    sim.step(10.0, HelmCommand(yaw, 1.0, surface=False))
    after = sim.truth
    assert (after.east_m - before.east_m) / 10.0 == pytest.approx(math.cos(yaw) + 0.3, abs=1e-9)
    assert (after.north_m - before.north_m) / 10.0 == pytest.approx(math.sin(yaw) - 0.2, abs=1e-9)


def test_depth_reaches_the_surface_and_the_survey_depth() -> None:
    sim = make_sim(1, start_depth_m=VEHICLE.depth_m)
    assert not sim.truth.at_surface
    surfacing: list[tuple[float, bool]] = []
    for _ in range(120):
        sim.step(0.1, HelmCommand(0.0, 1.0, surface=True))
        surfacing.append((sim.truth.depth_m, sim.truth.at_surface))
    depths = np.array([d for d, _ in surfacing])
    assert np.all(np.diff(depths) <= 1e-12)
    assert np.max(-np.diff(depths)) == pytest.approx(0.05)  # 0.5 m/s over 0.1 s
    assert all(at == (d < 0.2) for d, at in surfacing)
    assert sim.truth.depth_m == 0.0 and sim.truth.at_surface
    for _ in range(15):
        sim.step(1.0, HelmCommand(0.0, 1.0, surface=False))
    assert sim.truth.depth_m == VEHICLE.depth_m and not sim.truth.at_surface


# ---------------------------------------------------------------------------------------------- GPS


def test_gps_only_at_the_surface_and_at_the_configured_interval() -> None:
    sim = make_sim(4, start_depth_m=VEHICLE.depth_m, gps_fix_interval_s=5.0)
    submerged = run(sim, [HelmCommand(0.0, 1.0, surface=False)] * 60)
    assert all(f.gps is None for f in submerged)

    fixes: list[float] = []
    for _ in range(100):
        frame = sim.step(1.0, HelmCommand(0.0, 1.0, surface=True))
        if frame.gps is not None:
            assert sim.truth.at_surface
            assert frame.gps.t_s == frame.t_s
            assert frame.gps.sigma_m == NOISE.gps_sigma_m
            fixes.append(frame.gps.t_s)
    assert fixes[0] == pytest.approx(60.0 + 10.0)  # the first keyframe after reaching the surface
    assert np.diff(fixes) == pytest.approx(5.0)
    assert len(fixes) == 1 + (160 - 70) // 5

    dive = run(sim, [HelmCommand(0.0, 1.0, surface=False)] * 30)
    assert all(f.gps is None for f in dive)


def test_gps_respects_an_interval_that_is_not_a_multiple_of_the_step() -> None:
    sim = make_sim(5, gps_fix_interval_s=5.0)
    frames = run(sim, [HelmCommand(0.0, 1.0, surface=True)] * 60, dt_s=1.5)
    fixes = [f.t_s for f in frames if f.gps is not None]
    assert fixes[0] == pytest.approx(1.5)
    assert np.diff(fixes) == pytest.approx(6.0)


# ---------------------------------------------------------------------------------------------- noise


def test_dvl_residual_has_the_configured_std() -> None:
    sim = make_sim(11)
    residuals = []
    for cmd in zigzag(3000):
        before = sim.truth
        frame = sim.step(2.0, cmd)
        after = sim.truth
        c, s = math.cos(before.yaw_rad), math.sin(before.yaw_rad)
        de, dn = after.east_m - before.east_m, after.north_m - before.north_m
        true_body = ((c * de + s * dn) / 2.0, (-s * de + c * dn) / 2.0)
        residuals.append(np.subtract(frame.dvl_body_mps, true_body))
    r = np.array(residuals)
    assert np.abs(r.mean(axis=0)).max() < 0.1 * NOISE.dvl_sigma_mps
    np.testing.assert_allclose(r.std(axis=0, ddof=1), NOISE.dvl_sigma_mps, rtol=0.1)


def test_compass_error_is_a_random_walk_with_the_configured_increments() -> None:
    sim = make_sim(12)
    dt = 2.0
    errors = [wrap_angle(sim.compass_heading_rad - heading_from_yaw(sim.truth.yaw_rad))]
    assert errors[0] == pytest.approx(0.0, abs=1e-12)
    for cmd in zigzag(3000):
        frame = sim.step(dt, cmd)
        assert 0.0 <= frame.compass_heading_rad < 2.0 * math.pi
        assert frame.compass_heading_rad == sim.compass_heading_rad
        errors.append(wrap_angle(frame.compass_heading_rad - heading_from_yaw(sim.truth.yaw_rad)))
    increments = np.diff(errors)
    expected = math.radians(NOISE.heading_rw_sigma_deg_per_sqrt_s) * math.sqrt(dt)
    assert increments.std(ddof=1) == pytest.approx(expected, rel=0.1)
    # White increments: no lag-1 correlation (a white jitter on top would give -0.5).
    assert abs(np.corrcoef(increments[:-1], increments[1:])[0, 1]) < 0.1


def test_gps_and_depth_residuals_have_the_configured_std() -> None:
    sim = make_sim(13, gps_fix_interval_s=1.0)
    gps_res, depth_res = [], []
    for cmd in zigzag(2500, surface=True):
        frame = sim.step(1.0, cmd)
        assert frame.gps is not None
        gps_res.append((frame.gps.east_m - sim.truth.east_m, frame.gps.north_m - sim.truth.north_m))
        depth_res.append(frame.depth_m - sim.truth.depth_m)
    np.testing.assert_allclose(np.std(gps_res, axis=0, ddof=1), NOISE.gps_sigma_m, rtol=0.1)
    assert np.std(depth_res, ddof=1) == pytest.approx(NOISE.depth_sigma_m, rel=0.1)


# ---------------------------------------------------------------------------------------------- current


@pytest.mark.parametrize("internal_dt_s", [0.5, 5.0])
def test_current_is_stationary_gauss_markov(internal_dt_s: float) -> None:
    # The exact discretisation gives the same process whatever the internal step.
    current = CurrentConfig(mean_east_mps=0.3, mean_north_mps=-0.1, sigma_mps=0.25, tau_s=20.0)
    sim = make_sim(21, current=current, internal_dt_s=internal_dt_s)
    samples = []
    for cmd in zigzag(1600):
        sim.step(5.0, cmd)
        samples.append((sim.truth.current_east_mps, sim.truth.current_north_mps))
    c = np.array(samples)
    np.testing.assert_allclose(c.mean(axis=0), (0.3, -0.1), atol=0.05)
    np.testing.assert_allclose(c.std(axis=0, ddof=1), 0.25, rtol=0.2)
    for axis in range(2):
        lag1 = np.corrcoef(c[:-1, axis], c[1:, axis])[0, 1]
        assert lag1 == pytest.approx(math.exp(-5.0 / 20.0), abs=0.05)


# ---------------------------------------------------------------------------------------------- dead reckoning


def _adjoint(dx: float, dy: float, dth: float) -> npt.NDArray[np.float64]:
    """Pose2 adjoint map (GTSAM tangent order x, y, theta)."""
    c, s = math.cos(dth), math.sin(dth)
    return np.array([[c, -s, dy], [s, c, -dx], [0.0, 0.0, 1.0]])


def _between(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    de, dn = b[0] - a[0], b[1] - a[1]
    return (c * de + s * dn, -s * de + c * dn, wrap_angle(b[2] - a[2]))


def test_dead_reckoning_error_matches_the_propagated_covariance() -> None:
    dt, steps, runs = 1.0, 300, 200
    sigma_v = NOISE.dvl_sigma_mps
    q = math.radians(NOISE.heading_rw_sigma_deg_per_sqrt_s) ** 2
    Q = np.diag([(sigma_v * dt) ** 2, (sigma_v * dt) ** 2, q * dt])
    errors_track = np.empty((runs, 2))
    predicted_track = np.zeros((2, 2))
    for seed in range(runs):
        sim = make_sim(
            1000 + seed, start_speed_mps=VEHICLE.speed_mps, start_depth_m=VEHICLE.depth_m, internal_dt_s=0.5
        )
        t0 = sim.truth
        cmd = HelmCommand(t0.yaw_rad, VEHICLE.speed_mps, surface=False)
        # Dead reckoning exactly as the estimator builds its odometry: DVL * dt, compass increments.
        x, y, th = t0.east_m, t0.north_m, yaw_from_heading(sim.compass_heading_rad)
        prev_yaw_meas = th
        cov = np.zeros((3, 3))  # in the tangent space of the estimated pose (GTSAM convention)
        truth_prev = (t0.east_m, t0.north_m, t0.yaw_rad)
        for _ in range(steps):
            f = sim.step(dt, cmd)
            yaw_meas = yaw_from_heading(f.compass_heading_rad)
            dx, dy, dth = f.dvl_body_mps[0] * dt, f.dvl_body_mps[1] * dt, wrap_angle(yaw_meas - prev_yaw_meas)
            prev_yaw_meas = yaw_meas
            x += math.cos(th) * dx - math.sin(th) * dy
            y += math.sin(th) * dx + math.cos(th) * dy
            th = wrap_angle(th + dth)
            # Linearise compose about the true increment: Sigma <- Ad(u^-1) Sigma Ad(u^-1)^T + Q.
            truth_now = sim.truth_track[-1][1:]
            u = _between(truth_prev, truth_now)
            truth_prev = truth_now
            A = np.linalg.inv(_adjoint(*u))
            cov = A @ cov @ A.T + Q
        end = sim.truth
        # The current makes the vehicle crab, so along/cross-track is the direction of the ground track.
        track = math.atan2(end.north_m - t0.north_m, end.east_m - t0.east_m)
        # Tangent (body frame of the end pose) to world, then world to along/cross-track.
        rot = end.yaw_rad - track
        R = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
        predicted_track += R @ cov[:2, :2] @ R.T / runs
        c, s = math.cos(track), math.sin(track)
        de, dn = x - end.east_m, y - end.north_m
        errors_track[seed] = (c * de + s * dn, -s * de + c * dn)

    sample_var = errors_track.var(axis=0, ddof=1)
    predicted_var = np.diag(predicted_track)
    # Along track: mostly DVL noise (steps (sigma_v dt)^2 = 0.12 m^2 on a straight ground track; the
    # varying current bends it a little); cross track: dominated by the heading random walk (~10 m^2).
    assert predicted_var[0] == pytest.approx(steps * (sigma_v * dt) ** 2, rel=0.2)
    assert predicted_var[1] > 20 * predicted_var[0]
    np.testing.assert_allclose(sample_var, predicted_var, rtol=0.25)
    assert np.abs(errors_track.mean(axis=0)).max() < 3.0 * np.sqrt(predicted_var / runs).max()


# ---------------------------------------------------------------------------------------------- faults and inputs


@pytest.mark.parametrize("kind", ["dvl", "compass", "gps", "depth"])
def test_injected_nonfinite_readings_leave_everything_else_unchanged(kind: str) -> None:
    cmds = zigzag(12, surface=True)
    clean = run(make_sim(31, gps_fix_interval_s=3.0), cmds)
    sim = make_sim(31, gps_fix_interval_s=3.0)
    first = sim.step(1.0, cmds[0])
    sim.inject_nonfinite(kind, 2)  # type: ignore[arg-type]
    sim.inject_nonfinite(kind, 1)  # type: ignore[arg-type]
    faulty = [first] + [sim.step(1.0, c) for c in cmds[1:]]
    field = {"dvl": "dvl_body_mps", "compass": "compass_heading_rad", "gps": "gps", "depth": "depth_m"}[kind]
    for k, (a, b) in enumerate(zip(clean, faulty, strict=True)):
        if 1 <= k <= 3:
            value = getattr(b, field)
            if kind == "gps":
                assert value is not None and math.isnan(value.east_m) and math.isnan(value.north_m)
            else:
                assert np.all(np.isnan(value))
            assert dataclasses.replace(b, **{field: getattr(a, field)}) == a
        else:
            assert a == b


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="gps_fix_interval_s"):
        make_sim(gps_fix_interval_s=0.0)
    with pytest.raises(ValueError, match="internal_dt_s"):
        make_sim(internal_dt_s=-1.0)
    sim = make_sim()
    with pytest.raises(ValueError, match="dt_s"):
        sim.step(0.0, HelmCommand(0.0, 1.0, surface=False))
    with pytest.raises(ValueError, match="finite"):
        sim.step(1.0, HelmCommand(math.nan, 1.0, surface=False))
    with pytest.raises(ValueError, match="kind"):
        sim.inject_nonfinite("sonar", 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="count"):
        sim.inject_nonfinite("dvl", -1)


# ---------------------------------------------------------------------------------------------- start of a mission


def _start_nees(draw_start: bool, runs: int = 60, steps: int = 200) -> npt.NDArray[np.float64]:
    """(runs, 3) NEES of the smoother's newest pose at keyframes 1, steps / 2 and steps, started as a mission.

    The estimator starts as the vehicle core does: the prior ``estimator.prior_sigma_*`` around the
    configured start position and the first compass reading. ``draw_start`` draws the truth from that prior.
    """
    from fleet.config import EstimatorConfig
    from vehicle_agent.odometry import OdometryBuilder
    from vehicle_agent.smoother import TrajectorySmoother

    est = EstimatorConfig()
    kw = {"start_position_sigma_m": est.prior_sigma_m, "start_compass_sigma_deg": est.prior_sigma_deg}
    at = (1, steps // 2, steps)
    out = np.empty((runs, len(at)))
    for seed in range(runs):
        sim = make_sim(
            2000 + seed, start_speed_mps=VEHICLE.speed_mps, start_depth_m=VEHICLE.depth_m,
            **(kw if draw_start else {}),
        )
        odo = OdometryBuilder(NOISE, initial_heading_rad=sim.compass_heading_rad)
        sm = TrajectorySmoother(
            est, t0_s=0.0, east_m=VEHICLE.start_east_m, north_m=VEHICLE.start_north_m,
            yaw_rad=yaw_from_heading(sim.compass_heading_rad),
        )
        cmd = HelmCommand(sim.truth.yaw_rad, VEHICLE.speed_mps, surface=False)
        j = 0
        for k in range(1, steps + 1):
            f = sim.step(1.0, cmd)
            sm.add_odometry(odo.build(f.t_s, f.dt_s, f.dvl_body_mps, f.compass_heading_rad))
            if k in at:
                b, t = sm.belief(k), sim.truth
                c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
                g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # body tangent to local frame
                cov = g @ sm.cov_pose(k) @ g.T
                e = np.array([t.east_m - b.east_m, t.north_m - b.north_m, wrap_angle(t.yaw_rad - b.yaw_rad)])
                out[seed, j] = float(e @ np.linalg.solve(cov, e))
                j += 1
    return out


def test_estimator_is_consistent_from_the_start_when_the_truth_is_drawn_from_its_prior() -> None:
    from scipy.stats import chi2

    runs = 60
    nees = _start_nees(True, runs)
    # The mean of `runs` NEES values of a 3-dof pose is chi2(3 runs) / runs: two-sided 99 % bounds.
    lo, hi = chi2.ppf(0.005, 3 * runs) / runs, chi2.ppf(0.995, 3 * runs) / runs
    for j, m in enumerate(nees.mean(axis=0)):
        assert lo < m < hi, (j, m, lo, hi)
    # Without the draw the truth sits at the prior's mean with no compass error, and the estimator's
    # covariance over-bounds its error by far (what the draw is for).
    assert _start_nees(False, runs).mean(axis=0).max() < lo


def test_start_draw_leaves_every_other_reading_unchanged() -> None:
    a = make_sim(7)
    b = make_sim(7, start_position_sigma_m=1.0, start_compass_sigma_deg=2.0)
    assert a.start_en_m == (VEHICLE.start_east_m, VEHICLE.start_north_m)
    assert b.start_en_m != a.start_en_m
    assert a.truth.yaw_rad == b.truth.yaw_rad and a.compass_heading_rad != b.compass_heading_rad
    cmd = HelmCommand(0.3, 1.0, surface=False)
    for fa, fb in zip(run(a, [cmd] * 20), run(b, [cmd] * 20), strict=True):
        assert fa.dvl_body_mps == pytest.approx(fb.dvl_body_mps, abs=1e-9) and fa.depth_m == pytest.approx(fb.depth_m)
        # The compass error differs by the drawn start error and its increments are the same.
        assert wrap_angle(fb.compass_heading_rad - fa.compass_heading_rad) == pytest.approx(
            wrap_angle(b.compass_heading_rad - a.compass_heading_rad)
        )
    with pytest.raises(ValueError, match="start_position_sigma_m"):
        make_sim(start_position_sigma_m=-1.0)
