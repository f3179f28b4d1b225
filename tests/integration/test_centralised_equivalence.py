"""The decentralised cooperative estimate against one centralised batch over the whole team.

The vehicles of configs/two_vehicles.toml (and, for N = 3, a third beside them) on their zero-error
lawnmower paths, no packet loss. Every vehicle's own graph holds its own poses, its teammates' poses only at
communication times (joined by composed odometry factors), the ranges it took part in both ways, for N = 3
the ranges between the two others that their packets report, and, after marginalisation, one joint prior. A
centralised batch over every vehicle's every keyframe, every start prior and every range the vehicle's graph
holds is the reference: with nothing lost, each vehicle's estimate must carry the same information (the same
marginal covariance and mean), neither less (a dropped factor) nor more (a measurement counted twice).
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np
import pytest

import vehicle_agent.cooperative as coop
from fleet.config import load_config
from simulation.runner import FleetRun
from tests.conftest import REPO

T_S = 1500.0  # the time both estimates are compared at

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


THIRD = [  # N = 3: a third vehicle east of the other two
    'vehicles.auv3.workspace="450,-60:650,-60:650,-310:450,-310"',
    "vehicles.auv3.start_east_m=470.0",
    "vehicles.auv3.start_north_m=-30.0",
    "vehicles.auv3.start_heading_deg=180.0",
]


@pytest.fixture(scope="module", params=[2, 3], ids=["N=2", "N=3"])
def estimates(request: pytest.FixtureRequest) -> dict[str, Any]:
    # Per vehicle, every range its own graph holds, once (keyed by the two poses it joins).
    ranges: dict[str, dict[frozenset[tuple[str, float]], tuple[tuple[str, float], tuple[str, float], float, float]]] = {}
    third: dict[str, int] = {}
    add_range = coop.CooperativeEstimator._add_range
    add_third = coop.CooperativeEstimator._add_third_range

    def logged(self: Any, mate: Any, k_own: int, key_j: int, r2: float, sigma_r: float, r3: float, t_own: float, t_j: float) -> None:
        tof_m = coop._TOF_SPEED_MPS * r3 / self.cfg.channel.sound_speed_mps
        if self.smoother.num_keyframes - 1 <= round(T_S):  # known to this vehicle by T_S
            key = frozenset({(self.name, round(t_own, 3)), (mate.name, round(t_j, 3))})
            ranges.setdefault(self.name, {})[key] = ((self.name, t_own), (mate.name, t_j), float(r2), math.hypot(sigma_r, tof_m))
        add_range(self, mate, k_own, key_j, r2, sigma_r, r3, t_own, t_j)

    def logged_third(self: Any, mate: Any, key_j: int, other: Any, key_k: int, r2: float, t_s: float) -> None:
        tof_m = coop._TOF_SPEED_MPS * r2 / self.cfg.channel.sound_speed_mps
        if self.smoother.num_keyframes - 1 <= round(T_S):
            key = frozenset({(mate.name, round(t_s, 3)), (other.name, round(t_s, 3))})
            sigma = math.hypot(self.cfg.channel.range_sigma_m, tof_m)
            ranges.setdefault(self.name, {})[key] = ((mate.name, t_s), (other.name, t_s), float(r2), sigma)
            third[self.name] = third.get(self.name, 0) + 1
        add_third(self, mate, key_j, other, key_k, r2, t_s)

    mp = pytest.MonkeyPatch()
    request.addfinalizer(mp.undo)
    mp.setattr(coop.CooperativeEstimator, "_add_range", logged)
    mp.setattr(coop.CooperativeEstimator, "_add_third_range", logged_third)
    n_vehicles = int(request.param)
    cfg = load_config(
        REPO / "configs" / "two_vehicles.toml",
        ['mission.planner="zero-error"', "channel.loss_probability=0.0", f"mission.max_duration_s={T_S + 1}", "mission.seed=3"]
        + (THIRD if n_vehicles == 3 else []),
    )
    fleet = FleetRun(cfg)
    priors = {}
    for r in fleet.runs:
        r.record_events = True
        sm = r.core.estimator.smoother
        priors[r.name] = (sm.belief(0), sm.cov_pose(0))
    decentral: dict[str, Any] = {}
    relative: dict[str, Any] = {}
    while not fleet.done:
        fleet.step()
        for r in fleet.runs:
            if r.core.belief().t_s != T_S:
                continue
            decentral[r.name] = r.core.belief()
            # Own pose now and the teammate's at its latest transmission this vehicle used (the own pose
            # at that time may already be marginalised).
            assert r.core.coop is not None
            mate = r.core.coop.mates[next(m for m in fleet.by_name if m != r.name)]
            t_j = max(mate.node_times)
            sm = r.core.estimator.smoother
            k_own = sm.num_keyframes - 1
            key_j = mate.node_keys[t_j]
            joint = sm.joint_position_cov([sm.key(k_own), key_j])
            own, theirs = sm.belief(k_own), sm.foreign_pose(key_j)
            relative[r.name] = (mate.name, t_j, np.array([own.east_m - theirs.x(), own.north_m - theirs.y()]), _difference_cov(joint))
    # One centralised batch per vehicle, over what that vehicle knows: both vehicles' every keyframe (a
    # teammate's poses after its latest packet carry no range and change nothing), both start priors, and
    # every range the vehicle's graph holds.
    letter = {"auv1": "a", "auv2": "b", "auv3": "c"}
    k_at: dict[str, dict[float, int]] = {}
    base, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for r in fleet.runs:
        s = letter[r.name]
        b0, c0 = priors[r.name]
        pose = gtsam.Pose2(b0.east_m, b0.north_m, b0.yaw_rad)
        base.add(gtsam.PriorFactorPose2(gtsam.symbol(s, 0), pose, gtsam.noiseModel.Gaussian.Covariance(c0)))
        values.insert(gtsam.symbol(s, 0), pose)
        k_at[r.name] = {round(b0.t_s, 3): 0}
        for k, (odo, _, _) in enumerate(r.events, start=1):
            d = gtsam.Pose2(odo.dx_m, odo.dy_m, odo.dtheta_rad)
            noise = gtsam.noiseModel.Gaussian.Covariance(odo.cov)
            base.add(gtsam.BetweenFactorPose2(gtsam.symbol(s, k - 1), gtsam.symbol(s, k), d, noise))
            pose = pose.compose(d)
            values.insert(gtsam.symbol(s, k), pose)
            k_at[r.name][round(odo.t_s, 3)] = k
    central, central_rel = {}, {}
    for name, (mate, t_j, _, _) in relative.items():
        graph = gtsam.NonlinearFactorGraph(base)
        for (name_a, t_a), (name_b, t_b), r2, sigma in ranges[name].values():
            key_a = gtsam.symbol(letter[name_a], k_at[name_a][round(t_a, 3)])
            key_b = gtsam.symbol(letter[name_b], k_at[name_b][round(t_b, 3)])
            graph.add(gtsam.RangeFactorPose2(key_a, key_b, r2, gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
        marginals = gtsam.Marginals(graph, result)
        keys = [gtsam.symbol(letter[name], k_at[name][T_S]), gtsam.symbol(letter[mate], k_at[mate][t_j])]
        jm = marginals.jointMarginalCovariance(gtsam.KeyVector(keys))
        poses = [result.atPose2(k) for k in keys]
        rots = [np.array([[math.cos(q.theta()), -math.sin(q.theta())], [math.sin(q.theta()), math.cos(q.theta())]]) for q in poses]
        world = np.zeros((4, 4))
        for i in range(2):
            for j in range(2):
                world[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = rots[i] @ np.asarray(jm.at(keys[i], keys[j]))[:2, :2] @ rots[j].T
        central[name] = (poses[0], world[:2, :2])
        central_rel[name] = (np.array([poses[0].x() - poses[1].x(), poses[0].y() - poses[1].y()]), _difference_cov(world))
    return {
        "decentral": decentral,
        "central": central,
        "relative": relative,
        "central_relative": central_rel,
        "ranges": {name: len(r) for name, r in ranges.items()},
        "third": third,
        "n": n_vehicles,
    }


def _difference_cov(joint: np.ndarray) -> np.ndarray:
    """Covariance of p_a − p_b from the (4, 4) joint covariance of two positions."""
    d = np.hstack([np.eye(2), -np.eye(2)])
    out: np.ndarray = d @ joint @ d.T
    return out


def test_each_vehicle_holds_what_a_centralised_batch_over_the_team_knows(estimates: dict[str, Any]) -> None:
    assert all(n > 100 for n in estimates["ranges"].values())  # a range per 10 s slot, measured either way
    if estimates["n"] == 3:  # every vehicle also uses ranges between the two others
        assert set(estimates["third"]) == {"auv1", "auv2", "auv3"} and min(estimates["third"].values()) > 50, estimates["third"]
    for name, b in estimates["decentral"].items():
        p, cov = estimates["central"][name]
        sig_d = np.sqrt(np.diag(b.cov_en_m2))
        sig_c = np.sqrt(np.diag(cov))
        # The same uncertainty ...
        assert sig_d == pytest.approx(sig_c, rel=0.05), (name, sig_d, sig_c)
        # ... and the same estimate, well inside it.
        diff = np.array([b.east_m - p.x(), b.north_m - p.y()])
        assert float(diff @ np.linalg.solve(cov, diff)) < 0.25, (name, diff, sig_c)
    # The ranges' own information shows in the relative position of the two vehicles, which they measure
    # (their common drift they cannot): a range counted twice takes a fifth off it.
    for name, (_, _, rel_d, cov_d) in estimates["relative"].items():
        rel_c, cov_c = estimates["central_relative"][name]
        assert np.sqrt(np.diag(cov_d)) == pytest.approx(np.sqrt(np.diag(cov_c)), rel=0.05), (name, cov_d, cov_c)
        diff = rel_d - rel_c
        assert float(diff @ np.linalg.solve(cov_c, diff)) < 0.25, (name, diff)
