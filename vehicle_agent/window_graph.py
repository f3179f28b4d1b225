"""The smoother's window as a GTSAM factor graph, once teammates' poses joined it (cooperative estimation).

:class:`WindowGraph` holds the window's graph and estimate and every factor with the keys it touches, in
insertion order (marginalisation splits this list), and the foreign nodes: teammates' poses at
communication times, each hanging on an own keyframe it is marginalised with unless marked live.
It solves the window by Levenberg-Marquardt with ``gtsam.Marginals`` and marginalises by a partial
multifrontal elimination that leaves the joint prior over the window start and the live foreign nodes.

Not thread-safe: owned by its :class:`~vehicle_agent.smoother.TrajectorySmoother`.
"""

from __future__ import annotations

import math
from typing import Final

import gtsam
import numpy as np
import numpy.typing as npt

from fleet.errors import EstimatorError

__all__ = ["GTSAM_ERRORS", "WindowGraph", "chain_graph", "fix_factor", "joint_position_cov", "key", "pose2", "rot"]

# The exceptions GTSAM's pybind11 bindings raise (std::exception subclasses are mapped onto these).
GTSAM_ERRORS: Final = (RuntimeError, ValueError, IndexError)
_LM_RELATIVE_TOL: Final = 1e-10
_LM_ABSOLUTE_TOL: Final = 1e-10
_LM_MAX_ITERATIONS: Final = 100

F64Array = npt.NDArray[np.float64]
Factors = list[tuple[frozenset[int], gtsam.NonlinearFactor]]


def key(k: int) -> int:
    """GTSAM key of own keyframe ``k``."""
    return int(gtsam.symbol("x", k))


def fix_factor(k: int, east_m: float, north_m: float, sigma_m: float) -> gtsam.NonlinearFactor:
    """A GPS fix on own keyframe ``k``."""
    return gtsam.PoseTranslationPrior2D(key(k), np.array([east_m, north_m]), gtsam.noiseModel.Isotropic.Sigma(2, sigma_m))


def pose2(row: F64Array) -> gtsam.Pose2:
    return gtsam.Pose2(float(row[0]), float(row[1]), float(row[2]))


def rot(yaw_rad: float) -> F64Array:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


class WindowGraph:
    """The window's factor graph, estimate and foreign nodes (GTSAM back-end of the smoother)."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, factors: Factors) -> None:
        self.graph = graph
        self.values = values
        self.factors = factors
        # Foreign nodes: GTSAM key -> the own keyframe they hang on for the window.
        self.foreign: dict[int, int] = {}
        self.live: set[int] = set()

    def add(self, keys: frozenset[int], factor: gtsam.NonlinearFactor) -> None:
        self.graph.add(factor)
        self.factors.append((keys, factor))

    def add_odometry(self, k: int, delta: gtsam.Pose2, q: F64Array, pose: gtsam.Pose2) -> None:
        """The odometry factor from keyframe k - 1 to the new keyframe k, initialised at ``pose``."""
        factor = gtsam.BetweenFactorPose2(key(k - 1), key(k), delta, gtsam.noiseModel.Gaussian.Covariance(q))
        self.values.insert(key(k), pose)
        self.add(frozenset([key(k - 1), key(k)]), factor)

    def add_foreign_node(self, node: int, pose: gtsam.Pose2, anchor: int) -> None:
        try:
            self.values.insert(node, pose)
        except GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected foreign node {node}: {exc}") from exc
        self.foreign[node] = int(anchor)

    def solve(self, start: int, n: int) -> tuple[F64Array, F64Array]:
        """Levenberg-Marquardt and every own window pose's marginal; (poses (m, 3), marginals (m, 3, 3))."""
        keys = [key(k) for k in range(start, n)]
        try:
            params = gtsam.LevenbergMarquardtParams()
            params.setRelativeErrorTol(_LM_RELATIVE_TOL)
            params.setAbsoluteErrorTol(_LM_ABSOLUTE_TOL)
            params.setMaxIterations(_LM_MAX_ITERATIONS)
            result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, params).optimize()
            marginals = gtsam.Marginals(self.graph, result)
            covs = np.array([marginals.marginalCovariance(k) for k in keys])
            poses = [result.atPose2(k) for k in keys]
        except GTSAM_ERRORS as exc:
            raise EstimatorError(f"window solve over keyframes {start}..{n - 1} failed: {exc}") from exc
        self.values = result
        return np.array([(p.x(), p.y(), p.theta()) for p in poses]), covs

    def marginalize(self, start: int, t_sw: int) -> None:
        """Marginalise own keyframes ``start .. t_sw - 1`` and the foreign nodes hanging on them that are not
        live: a partial multifrontal elimination of the factors touching them, linearised at the current
        estimate, leaves one Gaussian factor over ``t_sw`` and the live foreign nodes they reach."""
        own = [key(k) for k in range(start, t_sw)]
        dropped = set(own) | {k for k, anchor in self.foreign.items() if anchor < t_sw and k not in self.live}
        old = gtsam.NonlinearFactorGraph()
        kept: Factors = []
        frontier: set[int] = set()
        for keys, factor in self.factors:
            if keys & dropped:
                old.add(factor)
                frontier |= keys - dropped
            else:
                kept.append((keys, factor))
        try:
            priors = self._eliminate(old, own + sorted(dropped - set(own)), frontier)
            graph = gtsam.NonlinearFactorGraph()
            for _, factor in priors + kept:
                graph.add(factor)
            for k in dropped:
                self.values.erase(k)
        except GTSAM_ERRORS as exc:
            raise EstimatorError(f"marginalising keyframes {start}..{t_sw - 1} failed: {exc}") from exc
        if not priors:
            raise EstimatorError(f"marginalising keyframes {start}..{t_sw - 1} left no prior on {t_sw}")
        self.graph = graph
        self.factors = priors + kept
        for k in dropped:
            self.foreign.pop(k, None)
        for k in self.foreign:  # live nodes older than the window now hang on its start
            self.foreign[k] = max(self.foreign[k], t_sw)

    def _eliminate(self, old: gtsam.NonlinearFactorGraph, order: list[int], frontier: set[int]) -> Factors:
        """The factors ``old`` leave on ``frontier`` once the keys ``order`` are eliminated, as
        LinearContainerFactors anchored at the current estimate."""
        linear = old.linearize(self.values)
        ordering = gtsam.Ordering()
        for k in order:
            ordering.push_back(k)
        _, remaining = linear.eliminatePartialMultifrontal(ordering)
        anchor = gtsam.Values()
        for k in sorted(frontier):
            anchor.insert(k, self.values.atPose2(k))
        priors: Factors = []
        for i in range(remaining.size()):
            gf = remaining.at(i)
            if gf is not None:
                lcf = gtsam.LinearContainerFactor(gf, anchor)
                priors.append((frozenset(int(k) for k in lcf.keys()), lcf))
        return priors

    def joint_position_cov(self, keys: list[int]) -> F64Array:
        """(2m, 2m) joint covariance of the positions of ``keys``, local (east, north) frame."""
        return joint_position_cov(self.graph, self.values, keys)


def joint_position_cov(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int]) -> F64Array:
    """(2m, 2m) joint covariance of the positions of ``keys`` in ``graph`` at ``values``, local (east, north)
    frame (GTSAM's marginals are in each pose's body frame)."""
    m = len(keys)
    out: F64Array = np.zeros((2 * m, 2 * m))
    try:
        joint = gtsam.Marginals(graph, values).jointMarginalCovariance(gtsam.KeyVector(keys))
        rots = [rot(values.atPose2(k).theta()) for k in keys]
        for i, ki in enumerate(keys):
            for j, kj in enumerate(keys):
                block = np.asarray(joint.at(ki, kj))[:2, :2]
                out[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = rots[i] @ block @ rots[j].T
    except GTSAM_ERRORS as exc:
        raise EstimatorError(f"joint marginal of {m} poses failed: {exc}") from exc
    return 0.5 * (out + out.T)


def chain_graph(
    start: int,
    x: F64Array,
    odo: F64Array,
    odo_cov: F64Array,
    fixes: list[tuple[int, float, float, float]],
    prior: tuple[F64Array, F64Array, F64Array],
    initial_prior: tuple[gtsam.Pose2, F64Array] | None,
) -> WindowGraph:
    """A chain window as a GTSAM graph (the same costs the chain solver solves).

    Args:
        start: the window start keyframe.
        x: (m, 3) poses of keyframes ``start ..``.
        odo, odo_cov: (m, 3), (m, 3, 3) the odometry that reached each keyframe (row 0 unused).
        fixes: (keyframe, east, north, sigma) of each position fix in the window.
        prior: the marginal prior on the window start, (anchor (3,), R (3, 3), b (3,)).
        initial_prior: (pose, covariance) of the initial prior, used instead of ``prior`` until the first
            marginalisation.
    """
    try:
        values = gtsam.Values()
        for i in range(x.shape[0]):
            values.insert(key(start + i), pose2(x[i]))
        factors: Factors = []
        k0 = key(start)
        if initial_prior is not None:
            pose0, cov0 = initial_prior
            first: gtsam.NonlinearFactor = gtsam.PriorFactorPose2(k0, pose0, gtsam.noiseModel.Gaussian.Covariance(cov0))
        else:
            anchor, r, b = prior
            at = gtsam.Values()
            at.insert(k0, pose2(anchor))
            first = gtsam.LinearContainerFactor(gtsam.JacobianFactor(k0, r, b, gtsam.noiseModel.Unit.Create(3)), at)
        factors.append((frozenset([k0]), first))
        for i in range(1, x.shape[0]):
            k = start + i
            noise = gtsam.noiseModel.Gaussian.Covariance(odo_cov[i].copy())
            factors.append((frozenset([key(k - 1), key(k)]), gtsam.BetweenFactorPose2(key(k - 1), key(k), pose2(odo[i]), noise)))
        for k, e, n, s in fixes:
            factors.append((frozenset([key(k)]), fix_factor(k, e, n, s)))
        graph = gtsam.NonlinearFactorGraph()
        for _, f in factors:
            graph.add(f)
    except GTSAM_ERRORS as exc:
        raise EstimatorError(f"gtsam rejected the window's factors: {exc}") from exc
    return WindowGraph(graph, values, factors)
