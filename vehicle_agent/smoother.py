"""MAP trajectory smoother over Pose2 keyframes with the adaptive sliding window of Paull et al. (2018).

The smoother holds a GTSAM factor graph over the keyframes of the current window ``[window_start, n - 1]``:
odometry ``BetweenFactorPose2`` factors, GPS ``PoseTranslationPrior2D`` factors, and one prior on the
window start (the initial prior on keyframe 0, later the Schur-complement marginal of every state that was
dropped, kept as a ``LinearContainerFactor``).

Between global updates nothing is optimised: the newest pose is dead-reckoned and its marginal covariance
propagated in O(1). A position fix makes a global update pending; :meth:`TrajectorySmoother.optimize` then
re-solves the window, recovers every marginal, measures each pose's information gain, moves the window
start forward (eq. 36/37 of the paper) and marginalises the states older than it.

Frames and conventions: the local frame is x east, y north (metres); yaw is GTSAM's Pose2 theta,
counter-clockwise from east. Covariances returned by :meth:`TrajectorySmoother.cov_pose` are in GTSAM's
Pose2 tangent order (x, y, theta) in the *body* frame of the pose (right perturbation
``x = x_hat * Exp(xi)``); :class:`~vehicle_agent.beliefs.PoseBelief` carries the position block rotated into
the local (east, north) frame.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Final

import gtsam
import numpy as np
import numpy.typing as npt

from fleet.config import EstimatorConfig
from fleet.errors import EstimatorError, NonFiniteReading
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix

__all__ = ["GlobalUpdate", "TrajectorySmoother"]

_log = logging.getLogger(__name__)

# The exceptions GTSAM's pybind11 bindings raise (std::exception subclasses are mapped onto these).
_GTSAM_ERRORS: Final = (RuntimeError, ValueError, IndexError)
_LM_RELATIVE_TOL: Final = 1e-10
_LM_ABSOLUTE_TOL: Final = 1e-10
_LM_MAX_ITERATIONS: Final = 100


def _key(k: int) -> int:
    """GTSAM key of keyframe ``k``."""
    return int(gtsam.symbol("x", k))


@dataclass(frozen=True, slots=True)
class GlobalUpdate:
    """What one global update changed, for the coverage engine to replay.

    Attributes:
        window_start_before: window start before the update; ``beliefs[i]`` is keyframe
            ``window_start_before + i``.
        window_start: the new window start t_sw (keyframes older than it were marginalised).
        beliefs: beliefs of keyframes ``window_start_before .. n - 1`` after the update (before
            marginalisation, so the oldest ones are still the smoothed MAP estimates).
        information_gain_nats: (m,) entropy decrease of each of those poses' position, nats.
    """

    window_start_before: int
    window_start: int
    beliefs: tuple[PoseBelief, ...]
    information_gain_nats: npt.NDArray[np.float64]


def _checked_cov(cov: npt.ArrayLike, what: str) -> npt.NDArray[np.float64]:
    """A (3, 3) symmetric positive definite covariance, or EstimatorError / NonFiniteReading."""
    c = np.array(cov, dtype=np.float64)
    if c.shape != (3, 3):
        raise EstimatorError(f"{what} covariance must have shape (3, 3), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise NonFiniteReading(f"{what} covariance holds NaN or infinity")
    if not np.allclose(c, c.T, rtol=1e-9, atol=1e-12):
        raise EstimatorError(f"{what} covariance is not symmetric")
    c = 0.5 * (c + c.T)
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError as exc:
        raise EstimatorError(f"{what} covariance is not positive definite") from exc
    return c


def _rot(yaw_rad: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


class TrajectorySmoother:
    """MAP smoother over a Pose2 trajectory with an adaptive sliding window and real marginalisation.

    Keyframes are numbered 0, 1, 2, ... for the whole mission. Only keyframes in
    ``[window_start, num_keyframes - 1]`` are kept; older ones live on only in the prior on the window start.

    Concurrency: not thread-safe; owned by the one thread that runs the vehicle's estimator.

    Window cap: the window never holds more than ``cfg.max_window_keyframes`` keyframes. When a new keyframe
    would exceed it, the oldest eighth of the cap is marginalised at once (as a global update marginalises),
    so the cost of a global update stays bounded however long the vehicle goes without a fix or a packet.

    Cost: :meth:`add_odometry` is O(1) (appends one factor and one value, propagates one 3x3 covariance;
    amortised O(1) for the cap's marginalisation).
    :meth:`optimize` is O(window size): a batch Levenberg–Marquardt solve, a Bayes-tree marginal for every
    window pose, and a partial elimination of the dropped states.
    """

    def __init__(
        self,
        cfg: EstimatorConfig,
        *,
        t0_s: float,
        east_m: float,
        north_m: float,
        yaw_rad: float,
        prior_cov: npt.ArrayLike | None = None,
    ) -> None:
        """Start the trajectory at keyframe 0.

        Args:
            cfg: estimator settings (window threshold, default prior, full-batch switch).
            t0_s: time of keyframe 0 (s).
            east_m, north_m: prior mean position, local frame (m).
            yaw_rad: prior mean yaw, counter-clockwise from east.
            prior_cov: (3, 3) prior covariance in Pose2 tangent (body) order; default
                ``diag(prior_sigma_m², prior_sigma_m², radians(prior_sigma_deg)²)``.

        Raises:
            NonFiniteReading: a prior value is NaN or infinite.
            EstimatorError: the prior covariance is not symmetric positive definite.
        """
        if not all(math.isfinite(v) for v in (t0_s, east_m, north_m, yaw_rad)):
            raise NonFiniteReading("smoother prior holds NaN or infinity")
        if prior_cov is None:
            sm, sr = cfg.prior_sigma_m, math.radians(cfg.prior_sigma_deg)
            prior_cov = np.diag([sm * sm, sm * sm, sr * sr])
        cov0 = _checked_cov(prior_cov, "prior")
        self._cfg = cfg
        pose0 = gtsam.Pose2(east_m, north_m, yaw_rad)
        try:
            prior = gtsam.PriorFactorPose2(_key(0), pose0, gtsam.noiseModel.Gaussian.Covariance(cov0))
            self._graph = gtsam.NonlinearFactorGraph()
            self._graph.add(prior)
            self._values = gtsam.Values()
            self._values.insert(_key(0), pose0)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected the prior: {exc}") from exc
        # Every factor of the window with the keys it touches, in insertion order; marginalisation splits
        # this list instead of querying the graph.
        self._factors: list[tuple[frozenset[int], gtsam.NonlinearFactor]] = [(frozenset([_key(0)]), prior)]
        # Foreign nodes (teammates' poses at communication times, cooperative estimation): GTSAM key ->
        # the own keyframe they hang on for the window (marginalised with it unless marked live).
        self._foreign: dict[int, int] = {}
        self._live: set[int] = set()
        self._start = 0
        # Per window keyframe (index k - window_start): time (s), mean pose, marginal covariance (3, 3) in
        # Pose2 tangent order. Covariances are the last global update's marginals, propagated for newer ones.
        self._times: list[float] = [float(t0_s)]
        self._poses: list[gtsam.Pose2] = [pose0]
        self._covs: list[npt.NDArray[np.float64]] = [cov0]
        self._pending = False

    # ------------------------------------------------------------------------------------------ properties

    @property
    def num_keyframes(self) -> int:
        """Number of keyframes since the start of the mission, n (the newest is n - 1)."""
        return self._start + len(self._poses)

    @property
    def window_start(self) -> int:
        """Oldest keyframe still in the window, t_sw."""
        return self._start

    @property
    def window_size(self) -> int:
        """Number of keyframes in the window."""
        return len(self._poses)

    @property
    def global_update_pending(self) -> bool:
        """Whether a position fix arrived since the last :meth:`optimize`."""
        return self._pending

    # ------------------------------------------------------------------------------------------ measurements

    def add_odometry(self, odo: Odometry) -> int:
        """Append keyframe k = n, reached from keyframe n - 1 by ``odo`` (body frame of n - 1).

        O(1): no optimisation. The new mean is the previous mean composed with the odometry; its marginal
        covariance is ``Ad(Δ⁻¹) Σ_{n-1} Ad(Δ⁻¹)ᵀ + Q`` (GTSAM's right-perturbation convention), which is
        exactly what ``gtsam.Marginals`` gives on the same chain at the composed means.

        When the window would exceed ``cfg.max_window_keyframes``, its oldest keyframes are marginalised
        (the window start moves; the caller's map follows it, :class:`~vehicle_agent.coverage_estimator.CoverageEstimator`).

        Returns:
            The new keyframe's index.

        Raises:
            NonFiniteReading: NaN or infinity in the odometry.
            EstimatorError: the covariance is not a (3, 3) symmetric positive definite matrix.
        """
        if not all(math.isfinite(v) for v in (odo.t_s, odo.dx_m, odo.dy_m, odo.dtheta_rad)):
            raise NonFiniteReading("odometry holds NaN or infinity")
        q = _checked_cov(odo.cov, "odometry")
        k = self.num_keyframes
        delta = gtsam.Pose2(odo.dx_m, odo.dy_m, odo.dtheta_rad)
        try:
            factor = gtsam.BetweenFactorPose2(
                _key(k - 1), _key(k), delta, gtsam.noiseModel.Gaussian.Covariance(q)
            )
            pose = self._poses[-1].compose(delta)
            self._graph.add(factor)
            self._values.insert(_key(k), pose)
            ad = delta.inverse().AdjointMap()
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected odometry to keyframe {k}: {exc}") from exc
        self._factors.append((frozenset([_key(k - 1), _key(k)]), factor))
        self._times.append(float(odo.t_s))
        self._poses.append(pose)
        self._covs.append(ad @ self._covs[-1] @ ad.T + q)
        cap = self._cfg.max_window_keyframes
        if not self._cfg.full_batch and self.window_size > cap:
            self._marginalize_before(self.num_keyframes - (cap - cap // 8))
        return k

    def add_position_fix(self, k: int, fix: PositionFix) -> None:
        """Constrain the position of keyframe ``k`` (in the window) by a GPS fix; a global update is pending.

        Raises:
            NonFiniteReading: NaN or infinity in the fix.
            EstimatorError: ``fix.sigma_m`` is not > 0.
            ValueError: ``k`` is not in the window.
        """
        if not all(math.isfinite(v) for v in (fix.t_s, fix.east_m, fix.north_m, fix.sigma_m)):
            raise NonFiniteReading("position fix holds NaN or infinity")
        if not fix.sigma_m > 0:
            raise EstimatorError(f"position fix sigma_m must be > 0, got {fix.sigma_m}")
        self._check_in_window(k, "position fix")
        try:
            factor = gtsam.PoseTranslationPrior2D(
                _key(k), np.array([fix.east_m, fix.north_m]), gtsam.noiseModel.Isotropic.Sigma(2, fix.sigma_m)
            )
            self._graph.add(factor)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected the position fix on keyframe {k}: {exc}") from exc
        self._factors.append((frozenset([_key(k)]), factor))
        self._pending = True

    # ------------------------------------------------------------------------------------------ foreign nodes

    def key(self, k: int) -> int:
        """GTSAM key of own keyframe ``k`` (for factors built outside, such as range factors)."""
        return _key(k)

    def add_foreign_node(self, key: int, pose: gtsam.Pose2, *, anchor: int) -> None:
        """Add a teammate's pose as a variable, initialised at ``pose``, that hangs on own keyframe ``anchor``.

        It is marginalised together with ``anchor`` (when the window start passes it) unless it is marked
        live with :meth:`set_live_foreign`; then it joins the joint prior on the window start instead.

        Raises:
            ValueError: the key exists, or ``anchor`` is not in the window.
        """
        if key in self._foreign or self._values.exists(key):
            raise ValueError(f"foreign node {gtsam.DefaultKeyFormatter(key)} exists")
        self._check_in_window(anchor, "foreign node anchor")
        try:
            self._values.insert(key, pose)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected foreign node {key}: {exc}") from exc
        self._foreign[key] = int(anchor)

    def has_node(self, key: int) -> bool:
        """Whether ``key`` (own or foreign) is a variable of the window."""
        return bool(self._values.exists(key))

    def set_live_foreign(self, keys: set[int]) -> None:
        """The foreign nodes later factors may still attach to; they survive marginalisation."""
        self._live = {k for k in keys if k in self._foreign}

    def foreign_pose(self, key: int) -> gtsam.Pose2:
        """Current estimate of a foreign node."""
        return self._values.atPose2(key)

    def foreign_nodes(self) -> dict[int, gtsam.Pose2]:
        """Every foreign node still in the window with its current estimate."""
        return {k: self._values.atPose2(k) for k in self._foreign}

    def add_factor(self, factor: gtsam.NonlinearFactor) -> None:
        """Add a factor over own keyframes and/or foreign nodes of the window; a global update is pending.

        Raises:
            ValueError: the factor touches a key that is not in the window.
        """
        keys = frozenset(int(k) for k in factor.keys())
        for k in keys:
            if not self._values.exists(k):
                raise ValueError(f"factor touches {gtsam.DefaultKeyFormatter(k)}, which is not in the window")
        self._graph.add(factor)
        self._factors.append((keys, factor))
        self._pending = True

    # ------------------------------------------------------------------------------------------ global update

    def optimize(self, *, max_window_start: int | None = None) -> GlobalUpdate | None:
        """Run the pending global update: re-solve the window, move the window start, marginalise.

        Args:
            max_window_start: upper bound on the new window start (the cooperative estimator passes its
                oldest contact point). A bound below the current start cannot bring states back and leaves
                the start where it is. Ignored with ``cfg.full_batch`` (the start stays 0).

        Returns:
            The update, with beliefs of keyframes ``window_start_before .. n - 1``; None when no fix is
            pending.

        Raises:
            EstimatorError: GTSAM failed or produced a non-finite estimate. A failed solve leaves the
                smoother as it was, with the fix still pending.
        """
        if not self._pending:
            return None
        start_before, n = self._start, self.num_keyframes
        keys = [_key(k) for k in range(start_before, n)]
        covs_before = np.array(self._covs)
        try:
            params = gtsam.LevenbergMarquardtParams()
            params.setRelativeErrorTol(_LM_RELATIVE_TOL)
            params.setAbsoluteErrorTol(_LM_ABSOLUTE_TOL)
            params.setMaxIterations(_LM_MAX_ITERATIONS)
            result = gtsam.LevenbergMarquardtOptimizer(self._graph, self._values, params).optimize()
            marginals = gtsam.Marginals(self._graph, result)
            covs_after = np.array([marginals.marginalCovariance(key) for key in keys])
            poses = [result.atPose2(key) for key in keys]
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(
                f"window solve over keyframes {start_before}..{n - 1} failed: {exc}"
            ) from exc
        if not np.all(np.isfinite(covs_after)) or not all(
            math.isfinite(p.x()) and math.isfinite(p.y()) and math.isfinite(p.theta()) for p in poses
        ):
            raise EstimatorError(f"window solve over keyframes {start_before}..{n - 1} is not finite")

        # Information gain per pose. The paper's eq. 37 thresholds the *difference* of covariance
        # determinants, ½(|Σ_{t'|t-1}| − |Σ_{t'|t}|) > ε₂, which depends on units; we use the exact Gaussian
        # entropy difference of its eq. 36, H_before − H_after = ½ ln(|Σ_before| / |Σ_after|), which is
        # scale-free. Only the 2x2 position block counts; a rotation to the world frame leaves its
        # determinant unchanged, so the body-frame block serves.
        det_before = np.linalg.det(covs_before[:, :2, :2])
        det_after = np.linalg.det(covs_after[:, :2, :2])
        if np.any(det_after <= 0) or np.any(det_before <= 0):
            raise EstimatorError(f"window marginals over keyframes {start_before}..{n - 1} are degenerate")
        gain = 0.5 * np.log(det_before / det_after)

        self._values = result
        self._poses = poses
        self._covs = list(covs_after)
        self._pending = False
        beliefs = tuple(self.belief(k) for k in range(start_before, n))

        t_sw = start_before
        if not self._cfg.full_batch:
            above = np.flatnonzero(gain > self._cfg.window_epsilon_nats)
            t_sw = start_before + int(above[0]) if above.size else n - 1
            if max_window_start is not None:
                t_sw = max(start_before, min(t_sw, int(max_window_start)))
            if t_sw > start_before:
                self._marginalize_before(t_sw)
        _log.debug(
            "global update over keyframes %s..%s: window start %s -> %s, max gain %.3g nats",
            start_before,
            n - 1,
            start_before,
            t_sw,
            float(gain.max()),
        )
        return GlobalUpdate(
            window_start_before=start_before, window_start=t_sw, beliefs=beliefs, information_gain_nats=gain
        )

    def _marginalize_before(self, t_sw: int) -> None:
        """Marginalise keyframes ``window_start .. t_sw - 1`` (and the foreign nodes hanging on them).

        Linearises the factors touching the dropped states at the current estimate and eliminates those
        states (Schur complement); what remains is one Gaussian factor over ``t_sw`` and the live foreign
        nodes those factors reach (the joint prior over every vehicle), kept as ``LinearContainerFactor``
        anchored at their current estimates.
        """
        dropped = {_key(k) for k in range(self._start, t_sw)}
        dropped |= {k for k, anchor in self._foreign.items() if anchor < t_sw and k not in self._live}
        old = gtsam.NonlinearFactorGraph()
        kept: list[tuple[frozenset[int], gtsam.NonlinearFactor]] = []
        frontier: set[int] = set()
        for keys, factor in self._factors:
            if keys & dropped:
                old.add(factor)
                frontier |= keys - dropped
            else:
                kept.append((keys, factor))
        try:
            linear = old.linearize(self._values)
            ordering = gtsam.Ordering()
            for k in range(self._start, t_sw):
                ordering.push_back(_key(k))
            for k in sorted(dropped - {_key(k) for k in range(self._start, t_sw)}):
                ordering.push_back(k)
            _, remaining = linear.eliminatePartialMultifrontal(ordering)
            anchor = gtsam.Values()
            for k in sorted(frontier):
                anchor.insert(k, self._values.atPose2(k))
            priors: list[tuple[frozenset[int], gtsam.NonlinearFactor]] = []
            for i in range(remaining.size()):
                gf = remaining.at(i)
                if gf is not None:
                    lcf = gtsam.LinearContainerFactor(gf, anchor)
                    priors.append((frozenset(int(k) for k in lcf.keys()), lcf))
            graph = gtsam.NonlinearFactorGraph()
            for _, factor in priors + kept:
                graph.add(factor)
            for k in dropped:
                self._values.erase(k)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"marginalising keyframes {self._start}..{t_sw - 1} failed: {exc}") from exc
        if not priors:
            raise EstimatorError(f"marginalising keyframes {self._start}..{t_sw - 1} left no prior on {t_sw}")
        drop = t_sw - self._start
        self._graph = graph
        self._factors = priors + kept
        for k in dropped:
            self._foreign.pop(k, None)
        for k in self._foreign:  # live nodes older than the window now hang on its start
            self._foreign[k] = max(self._foreign[k], t_sw)
        del self._times[:drop], self._poses[:drop], self._covs[:drop]
        self._start = t_sw

    # ------------------------------------------------------------------------------------------ queries

    def belief(self, k: int) -> PoseBelief:
        """Gaussian belief of keyframe ``k`` in the window, position covariance in the (east, north) frame.

        Raises:
            ValueError: ``k`` is not in the window.
        """
        i = self._check_in_window(k, "belief")
        pose = self._poses[i]
        yaw = pose.theta()
        # GTSAM's Pose2 marginal is in the body tangent frame (x = x_hat * Exp(xi)); the position part of xi
        # maps to the world as R(yaw) xi_xy, so Σ_en = R Σ_xy Rᵀ.
        r = _rot(yaw)
        cov_en = r @ self._covs[i][:2, :2] @ r.T
        cov_en = 0.5 * (cov_en + cov_en.T)
        cov_en.flags.writeable = False
        return PoseBelief(
            t_s=self._times[i], east_m=pose.x(), north_m=pose.y(), yaw_rad=yaw, cov_en_m2=cov_en
        )

    def cov_pose(self, k: int) -> npt.NDArray[np.float64]:
        """(3, 3) marginal covariance of keyframe ``k``, Pose2 tangent order (x, y, theta), body frame.

        Raises:
            ValueError: ``k`` is not in the window.
        """
        return self._covs[self._check_in_window(k, "cov_pose")].copy()

    def joint_position_cov(self, keys: list[int]) -> npt.NDArray[np.float64]:
        """(2m, 2m) joint covariance of the positions of ``keys`` (own or foreign), local (east, north) frame.

        Solved from the window's graph at the current estimate (a full marginal computation: for tests and
        diagnostics, not for every keyframe).

        Raises:
            ValueError: a key is not in the window.
            EstimatorError: GTSAM failed.
        """
        for k in keys:
            if not self._values.exists(k):
                raise ValueError(f"joint_position_cov: {gtsam.DefaultKeyFormatter(k)} is not in the window")
        m = len(keys)
        out: npt.NDArray[np.float64] = np.zeros((2 * m, 2 * m))
        try:
            joint = gtsam.Marginals(self._graph, self._values).jointMarginalCovariance(gtsam.KeyVector(keys))
            rots = [_rot(self._values.atPose2(k).theta()) for k in keys]
            for i, ki in enumerate(keys):
                for j, kj in enumerate(keys):
                    block = np.asarray(joint.at(ki, kj))[:2, :2]
                    out[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = rots[i] @ block @ rots[j].T
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"joint marginal of {m} poses failed: {exc}") from exc
        return 0.5 * (out + out.T)

    def trace_position_cov(self, k: int) -> float:
        """Trace of keyframe ``k``'s position covariance (m²); the same in body and world frames."""
        c = self._covs[self._check_in_window(k, "trace_position_cov")]
        return float(c[0, 0] + c[1, 1])

    def _check_in_window(self, k: int, what: str) -> int:
        """Index of keyframe ``k`` in the window lists, or ValueError."""
        n = self.num_keyframes
        if not isinstance(k, int | np.integer) or not self._start <= k < n:
            raise ValueError(f"{what}: keyframe {k!r} is not in the window [{self._start}, {n - 1}]")
        return int(k) - self._start
