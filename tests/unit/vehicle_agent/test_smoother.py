"""Tests of the adaptive sliding-window trajectory smoother."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.config import EstimatorConfig
from fleet.errors import EstimatorError, NonFiniteReading
from vehicle_agent.beliefs import Odometry, PositionFix
from vehicle_agent.smoother import GlobalUpdate, TrajectorySmoother

# One keyframe a second at 1 m/s: DVL 0.02 m/s per axis, heading random walk 0.06 deg/sqrt(s).
Q_ODO = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
GPS_SIGMA_M = 1.7


def _random_cov(rng: np.random.Generator, sigmas: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """A random covariance with the given standard deviations and random (moderate) correlations."""
    a = rng.normal(size=(3, 3))
    corr = a @ a.T + 3.0 * np.eye(3)
    d = np.sqrt(np.diag(corr))
    s = np.asarray(sigmas) * rng.uniform(0.5, 2.0)
    return corr / np.outer(d, d) * np.outer(s, s)


def _mission(
    rng: np.random.Generator, n: int, *, turn_sigma_rad: float = 0.01
) -> tuple[list[Odometry], list[gtsam.Pose2]]:
    """A random-walk-ish survey track: true poses 0..n and noisy odometry 1..n."""
    chol = np.linalg.cholesky(Q_ODO)
    truth = [gtsam.Pose2(0.5, -0.3, 0.32)]
    odos: list[Odometry] = []
    turn = 0.0
    for k in range(1, n + 1):
        turn = 0.98 * turn + rng.normal() * turn_sigma_rad
        truth.append(truth[-1].compose(gtsam.Pose2(1.0, 0.0, turn)))
        e = chol @ rng.normal(size=3)
        odos.append(Odometry(t_s=float(k), dx_m=1.0 + e[0], dy_m=e[1], dtheta_rad=turn + e[2], cov=Q_ODO))
    return odos, truth


def _fix(rng: np.random.Generator, k: int, truth: gtsam.Pose2) -> PositionFix:
    return PositionFix(
        t_s=float(k),
        east_m=truth.x() + GPS_SIGMA_M * rng.normal(),
        north_m=truth.y() + GPS_SIGMA_M * rng.normal(),
        sigma_m=GPS_SIGMA_M,
    )


def _smoother(**cfg: object) -> TrajectorySmoother:
    return TrajectorySmoother(EstimatorConfig(**cfg), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=0.3)  # type: ignore[arg-type]


def _dead_reckoned(n: int, seed: int = 3) -> tuple[TrajectorySmoother, list[gtsam.Pose2]]:
    rng = np.random.default_rng(seed)
    odos, truth = _mission(rng, n)
    sm = _smoother()
    for odo in odos:
        sm.add_odometry(odo)
    return sm, truth


# ---------------------------------------------------------------------------------------------- propagation


def _chain_marginals(
    pose0: gtsam.Pose2, cov0: npt.NDArray[np.float64], odos: list[Odometry]
) -> list[npt.NDArray[np.float64]]:
    """Marginal covariances of an odometry chain from gtsam.Marginals, at the dead-reckoned means."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(gtsam.symbol("c", 0), pose0, gtsam.noiseModel.Gaussian.Covariance(cov0)))
    values.insert(gtsam.symbol("c", 0), pose0)
    pose = pose0
    for k, odo in enumerate(odos, start=1):
        delta = gtsam.Pose2(odo.dx_m, odo.dy_m, odo.dtheta_rad)
        graph.add(
            gtsam.BetweenFactorPose2(
                gtsam.symbol("c", k - 1),
                gtsam.symbol("c", k),
                delta,
                gtsam.noiseModel.Gaussian.Covariance(odo.cov),
            )
        )
        pose = pose.compose(delta)
        values.insert(gtsam.symbol("c", k), pose)
    marginals = gtsam.Marginals(graph, values)
    return [marginals.marginalCovariance(gtsam.symbol("c", k)) for k in range(len(odos) + 1)]


# The reference, gtsam.Marginals, inverts the chain's information matrix and carries a round-off of about
# cond * 1e-16: the chains below are conditioned so that it stays well under the 1e-9 being checked (a
# 200-pose chain with 0.001 rad heading noise already reaches 1e-9 in Marginals, while the propagation
# agrees with an extended-precision recursion to 1e-15).


def test_propagated_covariance_equals_gtsam_marginals_on_a_chain() -> None:
    rng = np.random.default_rng(11)
    cov0 = _random_cov(rng, (1.0, 1.0, 0.035))
    sm = TrajectorySmoother(
        EstimatorConfig(), t0_s=5.0, east_m=3.0, north_m=-4.0, yaw_rad=2.5, prior_cov=cov0
    )
    odos = [
        Odometry(
            t_s=5.0 + k,
            dx_m=1.0 + 0.3 * rng.normal(),
            dy_m=0.3 * rng.normal(),
            dtheta_rad=0.2 * rng.normal(),
            cov=_random_cov(rng, (0.05, 0.05, 0.005)),
        )
        for k in range(1, 101)
    ]
    for odo in odos:
        sm.add_odometry(odo)
    expected = _chain_marginals(gtsam.Pose2(3.0, -4.0, 2.5), cov0, odos)
    for k, cov in enumerate(expected):
        np.testing.assert_allclose(sm.cov_pose(k), cov, rtol=1e-9, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 50),
    yaw0=st.floats(-math.pi, math.pi),
    turn=st.floats(0.0, 0.5),
)
def test_propagation_matches_marginals_for_any_chain(seed: int, n: int, yaw0: float, turn: float) -> None:
    rng = np.random.default_rng(seed)
    cov0 = _random_cov(rng, (1.0, 1.0, 0.1))
    sm = TrajectorySmoother(
        EstimatorConfig(), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=yaw0, prior_cov=cov0
    )
    odos = [
        Odometry(
            t_s=float(k),
            dx_m=1.0 + rng.normal(),
            dy_m=rng.normal(),
            dtheta_rad=turn * rng.normal(),
            cov=_random_cov(rng, (0.1, 0.1, 0.02)),
        )
        for k in range(1, n + 1)
    ]
    for odo in odos:
        sm.add_odometry(odo)
    expected = _chain_marginals(gtsam.Pose2(0.0, 0.0, yaw0), cov0, odos)
    for k, cov in enumerate(expected):
        np.testing.assert_allclose(sm.cov_pose(k), cov, rtol=1e-9, atol=1e-9)


def test_odometry_only_changes_no_earlier_pose_and_runs_no_optimisation() -> None:
    sm, _ = _dead_reckoned(50)  # keyframes 0..50
    before = [sm.cov_pose(k) for k in range(51)]
    last = sm.belief(50)
    assert sm.add_odometry(Odometry(t_s=51.0, dx_m=1.0, dy_m=0.5, dtheta_rad=0.1, cov=Q_ODO)) == 51
    for k in range(51):
        np.testing.assert_array_equal(sm.cov_pose(k), before[k])
    after = sm.belief(50)
    assert (after.east_m, after.north_m, after.yaw_rad) == (last.east_m, last.north_m, last.yaw_rad)
    # The new mean is the previous one composed with the odometry.
    new = sm.belief(51)
    expected = gtsam.Pose2(last.east_m, last.north_m, last.yaw_rad).compose(gtsam.Pose2(1.0, 0.5, 0.1))
    assert (new.east_m, new.north_m, new.yaw_rad) == pytest.approx(
        (expected.x(), expected.y(), expected.theta())
    )
    assert new.t_s == 51.0
    assert sm.optimize() is None  # nothing pending: no global update
    assert sm.num_keyframes == 52 and sm.window_start == 0 and sm.window_size == 52


def test_belief_rotates_the_position_covariance_into_the_world_frame() -> None:
    cov_body = np.diag([4.0, 1.0, 0.01])
    sm = TrajectorySmoother(
        EstimatorConfig(), t0_s=0.0, east_m=1.0, north_m=2.0, yaw_rad=math.pi / 2, prior_cov=cov_body
    )
    b = sm.belief(0)
    # Heading north: the body x (forward) axis is north, so the large variance is along north.
    np.testing.assert_allclose(b.cov_en_m2, np.diag([1.0, 4.0]), atol=1e-12)
    assert (b.east_m, b.north_m, b.yaw_rad) == (1.0, 2.0, pytest.approx(math.pi / 2))
    assert sm.trace_position_cov(0) == pytest.approx(5.0)


def test_joint_position_cov_holds_each_belief_and_their_correlation() -> None:
    sm, _ = _dead_reckoned(40)
    sm.add_position_fix(39, PositionFix(t_s=sm.belief(39).t_s, east_m=sm.belief(39).east_m, north_m=sm.belief(39).north_m, sigma_m=1.0))
    assert sm.optimize() is not None
    keys = [sm.key(5), sm.key(30)]
    joint = sm.joint_position_cov(keys)
    np.testing.assert_allclose(joint[:2, :2], sm.belief(5).cov_en_m2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(joint[2:, 2:], sm.belief(30).cov_en_m2, rtol=1e-6, atol=1e-9)
    # Dead reckoning joins them: the difference is far better known than either pose.
    d = np.hstack([np.eye(2), -np.eye(2)])
    assert np.trace(d @ joint @ d.T) < np.trace(joint[:2, :2]) + np.trace(joint[2:, 2:])
    with pytest.raises(ValueError, match="not in the window"):
        sm.joint_position_cov([int(gtsam.symbol("q", 1))])


# ---------------------------------------------------------------------------------------------- window vs batch


@pytest.mark.slow
def test_sliding_window_agrees_with_full_batch() -> None:
    rng = np.random.default_rng(2018)
    n = 1520
    odos, truth = _mission(rng, n)
    fix_at = {s + d for s in range(300, n + 1, 300) for d in (0, 5, 10, 15, 20)}
    win = _smoother()
    full = _smoother(full_batch=True)
    starts: list[int] = []
    for k, odo in enumerate(odos, start=1):
        assert win.add_odometry(odo) == k
        full.add_odometry(odo)
        if k not in fix_at:
            continue
        fix = _fix(rng, k, truth[k])
        win.add_position_fix(k, fix)
        full.add_position_fix(k, fix)
        up_w, up_f = win.optimize(), full.optimize()
        assert up_w is not None and up_f is not None
        assert up_f.window_start == 0 and full.window_start == 0
        assert len(up_w.beliefs) == k + 1 - up_w.window_start_before == up_w.information_gain_nats.shape[0]
        assert np.all(up_w.information_gain_nats > -1e-9)  # information never hurts
        for i, b in enumerate(up_w.beliefs):
            ref = up_f.track.belief(up_w.window_start_before + i)  # not .beliefs: it builds every belief
            assert math.hypot(b.east_m - ref.east_m, b.north_m - ref.north_m) < 0.05
        for j in range(win.window_start, k + 1):
            bw, bf = win.belief(j), full.belief(j)
            assert math.hypot(bw.east_m - bf.east_m, bw.north_m - bf.north_m) < 0.05
        t_sw = win.window_start
        c_w, c_f = win.cov_pose(t_sw), full.cov_pose(t_sw)
        assert np.linalg.norm(c_w - c_f) / np.linalg.norm(c_f) < 0.05
        starts.append(t_sw)
    assert starts == sorted(starts)
    assert starts[-1] > 600
    assert win.window_size < 700
    assert full.window_size == n + 1


# ---------------------------------------------------------------------------------------------- information gain


def test_information_gain_is_largest_just_before_a_fix() -> None:
    sm, truth = _dead_reckoned(300)
    sm.add_position_fix(300, _fix(np.random.default_rng(5), 300, truth[300]))
    up = sm.optimize()
    assert isinstance(up, GlobalUpdate)
    g = up.information_gain_nats
    assert up.window_start_before == 0 and g.shape == (301,)
    assert g[290:300].min() > g[:10].max()
    assert g[-1] == g.max()
    above = np.flatnonzero(g > EstimatorConfig().window_epsilon_nats)
    assert above.size
    assert up.window_start <= up.window_start_before + int(above[0])
    assert sm.window_start == up.window_start


def test_no_appreciable_gain_moves_the_window_to_the_newest_pose() -> None:
    sm, _ = _dead_reckoned(100)
    b = sm.belief(100)
    # A fix a kilometre wide carries almost no information.
    sm.add_position_fix(100, PositionFix(t_s=100.0, east_m=b.east_m, north_m=b.north_m, sigma_m=1000.0))
    up = sm.optimize()
    assert up is not None
    assert np.all(up.information_gain_nats < EstimatorConfig().window_epsilon_nats)
    assert up.window_start == sm.window_start == 100
    assert sm.window_size == 1
    # The marginal prior reproduces the newest pose's belief, and the smoother carries on from it.
    np.testing.assert_allclose(sm.belief(100).cov_en_m2, up.beliefs[-1].cov_en_m2, rtol=1e-12)
    sm.add_odometry(Odometry(t_s=101.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=Q_ODO))
    sm.add_position_fix(101, PositionFix(t_s=101.0, east_m=b.east_m, north_m=b.north_m, sigma_m=2.0))
    up = sm.optimize()
    assert up is not None and up.window_start_before == 100
    assert up.information_gain_nats[-1] > 0.05


# ---------------------------------------------------------------------------------------------- window cap


def test_max_window_start_caps_the_start() -> None:
    sm, _ = _dead_reckoned(100)
    b = sm.belief(100)
    sm.add_position_fix(100, PositionFix(t_s=100.0, east_m=b.east_m, north_m=b.north_m, sigma_m=1000.0))
    up = sm.optimize(max_window_start=40)
    assert up is not None and up.window_start == sm.window_start == 40
    assert sm.window_size == 61
    # A cap below the current start cannot bring marginalised states back.
    sm.add_position_fix(100, PositionFix(t_s=100.0, east_m=b.east_m, north_m=b.north_m, sigma_m=1000.0))
    up = sm.optimize(max_window_start=10)
    assert up is not None and up.window_start_before == 40 and up.window_start == 40


def test_full_batch_never_marginalises() -> None:
    rng = np.random.default_rng(9)
    odos, _ = _mission(rng, 200)
    sm = _smoother(full_batch=True)
    for odo in odos:
        sm.add_odometry(odo)
    sm.add_position_fix(200, PositionFix(t_s=200.0, east_m=0.0, north_m=0.0, sigma_m=1000.0))
    up = sm.optimize()
    assert up is not None and up.window_start == 0 and sm.window_size == 201


# ---------------------------------------------------------------------------------------------- bad input


def test_bad_input_raises_the_documented_errors() -> None:
    sm, _ = _dead_reckoned(10)
    good = Odometry(t_s=11.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=Q_ODO)
    with pytest.raises(NonFiniteReading):
        sm.add_odometry(dataclasses.replace(good, dx_m=math.nan))
    with pytest.raises(NonFiniteReading):
        sm.add_odometry(dataclasses.replace(good, dtheta_rad=math.inf))
    with pytest.raises(NonFiniteReading):
        sm.add_odometry(dataclasses.replace(good, cov=np.diag([1e-4, math.nan, 1e-6])))
    with pytest.raises(EstimatorError):
        sm.add_odometry(dataclasses.replace(good, cov=np.diag([1e-4, -1e-4, 1e-6])))
    with pytest.raises(EstimatorError):
        sm.add_odometry(dataclasses.replace(good, cov=np.zeros((3, 3))))
    with pytest.raises(EstimatorError):
        sm.add_odometry(
            dataclasses.replace(good, cov=np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
        )
    with pytest.raises(EstimatorError):
        sm.add_odometry(dataclasses.replace(good, cov=np.eye(2)))
    fix = PositionFix(t_s=10.0, east_m=1.0, north_m=2.0, sigma_m=1.7)
    with pytest.raises(EstimatorError):
        sm.add_position_fix(10, dataclasses.replace(fix, sigma_m=0.0))
    with pytest.raises(EstimatorError):
        sm.add_position_fix(10, dataclasses.replace(fix, sigma_m=-1.0))
    with pytest.raises(NonFiniteReading):
        sm.add_position_fix(10, dataclasses.replace(fix, east_m=math.nan))
    with pytest.raises(ValueError):
        sm.add_position_fix(11, fix)
    with pytest.raises(ValueError):
        sm.add_position_fix(-1, fix)
    with pytest.raises(ValueError):
        sm.belief(11)
    with pytest.raises(EstimatorError):
        TrajectorySmoother(
            EstimatorConfig(), t0_s=0.0, east_m=0.0, north_m=0.0, yaw_rad=0.0, prior_cov=-np.eye(3)
        )
    with pytest.raises(NonFiniteReading):
        TrajectorySmoother(EstimatorConfig(), t0_s=0.0, east_m=math.nan, north_m=0.0, yaw_rad=0.0)
    # Nothing was added by the rejected calls.
    assert sm.num_keyframes == 11 and not sm.global_update_pending
    assert sm.optimize() is None


def test_an_odometry_covariance_changed_in_place_is_checked_again() -> None:
    """The smoother keeps the last odometry covariance's check and factor; a caller that reuses one array
    and rewrites it must still get the rewritten matrix checked and used."""
    sm, _ = _dead_reckoned(3)
    cov = Q_ODO.copy()
    sm.add_odometry(Odometry(t_s=4.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=cov))
    cov[0, 0] = -1e-4
    with pytest.raises(EstimatorError):
        sm.add_odometry(Odometry(t_s=5.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=cov))
    cov[0, 0] = 4.0 * Q_ODO[0, 0]
    sm.add_odometry(Odometry(t_s=5.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=cov))
    # The propagated covariance used the rewritten matrix: compare a smoother given fresh arrays.
    ref, _ = _dead_reckoned(3)
    ref.add_odometry(Odometry(t_s=4.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=Q_ODO.copy()))
    ref.add_odometry(Odometry(t_s=5.0, dx_m=1.0, dy_m=0.0, dtheta_rad=0.0, cov=np.diag([4.0, 1.0, 1.0]) @ Q_ODO))
    np.testing.assert_array_equal(sm.belief(5).cov_en_m2, ref.belief(5).cov_en_m2)
    assert not np.array_equal(sm.belief(5).cov_en_m2, sm.belief(4).cov_en_m2)


def test_fix_before_the_window_start_is_rejected() -> None:
    sm, truth = _dead_reckoned(300)
    sm.add_position_fix(300, _fix(np.random.default_rng(1), 300, truth[300]))
    sm.optimize()
    sm.add_position_fix(300, PositionFix(t_s=300.0, east_m=0.0, north_m=0.0, sigma_m=1e4))
    sm.optimize()
    assert sm.window_start == 300
    with pytest.raises(ValueError):
        sm.add_position_fix(sm.window_start - 1, PositionFix(t_s=0.0, east_m=0.0, north_m=0.0, sigma_m=1.7))
    with pytest.raises(ValueError):
        sm.cov_pose(sm.window_start - 1)


def test_gtsam_failure_is_an_estimator_error(monkeypatch: pytest.MonkeyPatch) -> None:
    sm, truth = _dead_reckoned(20)
    # A teammate's pose hands the window to GTSAM.
    sm.add_foreign_node(int(gtsam.symbol("A", 0)), gtsam.Pose2(5.0, 5.0, 0.0), anchor=20)
    sm.add_factor(gtsam.PriorFactorPose2(int(gtsam.symbol("A", 0)), gtsam.Pose2(5.0, 5.0, 0.0), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    assert sm.uses_graph
    sm.add_position_fix(20, _fix(np.random.default_rng(1), 20, truth[20]))

    def broken(*args: object) -> object:
        raise RuntimeError(
            "Indeterminant linear system detected while working near variable 8646911284551352320"
        )

    monkeypatch.setattr(gtsam, "LevenbergMarquardtOptimizer", broken)
    with pytest.raises(EstimatorError) as info:
        sm.optimize()
    assert isinstance(info.value.__cause__, RuntimeError)
    assert sm.global_update_pending and sm.window_size == 21
    monkeypatch.undo()
    assert sm.optimize() is not None


def test_a_diverging_chain_solve_is_an_estimator_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import vehicle_agent.smoother as smoother_module

    sm, truth = _dead_reckoned(20)
    sm.add_position_fix(20, _fix(np.random.default_rng(1), 20, truth[20]))
    monkeypatch.setattr(smoother_module, "chain_solve", lambda *args: -1)
    with pytest.raises(EstimatorError, match="diverged"):
        sm.optimize()
    assert sm.global_update_pending and sm.window_size == 21
    monkeypatch.undo()
    assert sm.optimize() is not None


# ---------------------------------------------------------------------------------------------- back-ends


def _graph_twin(sm: TrajectorySmoother) -> TrajectorySmoother:
    """The same smoother handed to GTSAM (a teammate's pose with a prior of its own, unconnected)."""
    key = int(gtsam.symbol("A", 0))
    sm.add_foreign_node(key, gtsam.Pose2(), anchor=sm.num_keyframes - 1)
    sm.add_factor(gtsam.PriorFactorPose2(key, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    return sm


def test_the_chain_back_end_solves_what_gtsam_solves() -> None:
    """Same mission, one smoother solving its window as a chain, one with GTSAM: the same estimate, the same
    marginals, the same window moves, before and after marginalisation (the prior a chain leaves)."""
    rng = np.random.default_rng(77)
    odos, truth = _mission(rng, 900, turn_sigma_rad=0.03)
    chain, graph = _smoother(), _graph_twin(_smoother())
    graph.optimize()  # the teammate's prior alone
    for k, odo in enumerate(odos, start=1):
        chain.add_odometry(odo)
        graph.add_odometry(odo)
        if k % 150 in (0, 5, 10):
            fix = _fix(rng, k, truth[k])
            chain.add_position_fix(k, fix)
            graph.add_position_fix(k, fix)
            uc, ug = chain.optimize(), graph.optimize()
            assert uc is not None and ug is not None
            assert (uc.window_start_before, uc.window_start) == (ug.window_start_before, ug.window_start)
            np.testing.assert_allclose(uc.information_gain_nats, ug.information_gain_nats, atol=1e-6)
            for j in range(chain.window_start, k + 1):
                bc, bg = chain.belief(j), graph.belief(j)
                # LM stops at a relative error change of 1e-10, so the two marginalise at points a little apart:
                # 0.1 mm apart after 900 keyframes.
                assert math.hypot(bc.east_m - bg.east_m, bc.north_m - bg.north_m) < 1e-3
                np.testing.assert_allclose(chain.cov_pose(j), graph.cov_pose(j), rtol=1e-3, atol=1e-6)
    assert not chain.uses_graph and graph.uses_graph and chain.window_start > 400


# ---------------------------------------------------------------------------------------------- keyframe cap


def test_the_window_never_exceeds_its_cap_and_marginalising_a_chain_changes_no_belief() -> None:
    rng = np.random.default_rng(21)
    odos, _ = _mission(rng, 400)
    capped, free = _smoother(max_window_keyframes=64), _smoother(max_window_keyframes=1000)
    sizes = []
    for odo in odos:
        capped.add_odometry(odo)
        free.add_odometry(odo)
        sizes.append(capped.window_size)
    assert max(sizes) == 64 and min(sizes[100:]) >= 64 - 64 // 8
    assert capped.window_start > 300 and free.window_start == 0
    # Dead reckoning only: the marginal prior on the start reproduces the chain exactly.
    for k in range(capped.window_start, 401):
        np.testing.assert_allclose(capped.cov_pose(k), free.cov_pose(k), rtol=1e-9, atol=1e-12)
        bc, bf = capped.belief(k), free.belief(k)
        assert (bc.east_m, bc.north_m, bc.yaw_rad) == pytest.approx((bf.east_m, bf.north_m, bf.yaw_rad), abs=1e-9)


def test_a_capped_window_stays_consistent() -> None:
    """NEES of the newest position over missions with rare fixes, cap far below the time between fixes."""
    nees, rel = [], []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        odos, truth = _mission(rng, 600)
        sm = _smoother(max_window_keyframes=48)
        sm_ref = _smoother(max_window_keyframes=1000)
        for k, odo in enumerate(odos, start=1):
            sm.add_odometry(odo)
            sm_ref.add_odometry(odo)
            if k % 200 == 0:
                fix = _fix(rng, k, truth[k])
                for s in (sm, sm_ref):
                    s.add_position_fix(k, fix)
                    s.optimize()
        b = sm.belief(600)
        d = np.array([b.east_m - truth[600].x(), b.north_m - truth[600].y()])
        nees.append(float(d @ np.linalg.solve(b.cov_en_m2, d)))
        ref = sm_ref.belief(600)
        assert math.hypot(b.east_m - ref.east_m, b.north_m - ref.north_m) < 0.05
        rel.append(float(np.linalg.norm(b.cov_en_m2 - ref.cov_en_m2) / np.linalg.norm(ref.cov_en_m2)))
    # The cap fixes old linearisation points: the newest covariance moves by under 2 % (0.6 % measured).
    assert max(rel) < 0.02, max(rel)
    # 40 draws of a chi-square with 2 degrees of freedom: the mean is 2 within about +-0.9 (3 sigma).
    assert 2.0 - 0.9 < float(np.mean(nees)) < 2.0 + 0.9, float(np.mean(nees))
