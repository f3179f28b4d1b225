"""MAP trajectory smoother over Pose2 keyframes with the adaptive sliding window of Paull et al. (2018).

The smoother holds the factor graph over the keyframes of the current window ``[window_start, n - 1]``:
odometry ``BetweenFactorPose2`` factors, GPS ``PoseTranslationPrior2D`` factors, and one prior on the
window start (the initial prior on keyframe 0, later the Schur-complement marginal of every state that was
dropped, a ``LinearContainerFactor``).

Between global updates nothing is optimised: the newest pose is dead-reckoned and its marginal covariance
propagated in O(1). A position fix makes a global update pending; :meth:`TrajectorySmoother.optimize` then
re-solves the window, recovers every marginal, measures each pose's information gain, moves the window
start forward (eq. 36/37 of the paper) and marginalises the states older than it.

Two back-ends solve the same graph. While the window holds only the vehicle's own keyframes (one vehicle,
or a team before its first packet, or one that hears nothing), the graph is a chain and a compiled
block-tridiagonal Gauss-Newton solves it in place: every marginal comes from the same elimination, in
O(window) with a small constant, and marginalising is one partial elimination of the chain (the kernels at
the end of this module; ``tests/unit/vehicle_agent/test_smoother.py`` checks them against GTSAM). Once a
teammate's pose joins (cooperative estimation), the window is handed to GTSAM as a factor graph and solved
by Levenberg-Marquardt with ``gtsam.Marginals``, as before.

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
from numba import njit

from fleet.config import EstimatorConfig
from fleet.errors import EstimatorError, NonFiniteReading
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix

__all__ = ["GlobalUpdate", "TrajectorySmoother", "WindowTrack"]

_log = logging.getLogger(__name__)

# The exceptions GTSAM's pybind11 bindings raise (std::exception subclasses are mapped onto these).
_GTSAM_ERRORS: Final = (RuntimeError, ValueError, IndexError)
_LM_RELATIVE_TOL: Final = 1e-10
_LM_ABSOLUTE_TOL: Final = 1e-10
_LM_MAX_ITERATIONS: Final = 100
_GN_STEP_TOL: Final = 1e-10  # chain back-end: converged when no pose moves more than this (m, rad)
_GN_MAX_ITERATIONS: Final = 50

F64Array = npt.NDArray[np.float64]


def _key(k: int) -> int:
    """GTSAM key of keyframe ``k``."""
    return int(gtsam.symbol("x", k))


@dataclass(frozen=True, slots=True)
class WindowTrack:
    """Beliefs of consecutive keyframes as arrays (what the coverage engine replays).

    Attributes:
        t_s: (m,) times.
        east_m, north_m, yaw_rad: (m,) mean poses, local frame, yaw counter-clockwise from east.
        cov_en_m2: (m, 3) position covariance (east-east, east-north, north-north), local frame.
    """

    t_s: F64Array
    east_m: F64Array
    north_m: F64Array
    yaw_rad: F64Array
    cov_en_m2: F64Array

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def belief(self, i: int) -> PoseBelief:
        c = self.cov_en_m2[i]
        cov = np.array([[c[0], c[1]], [c[1], c[2]]])
        cov.flags.writeable = False
        return PoseBelief(
            t_s=float(self.t_s[i]), east_m=float(self.east_m[i]), north_m=float(self.north_m[i]),
            yaw_rad=float(self.yaw_rad[i]), cov_en_m2=cov,
        )


@dataclass(frozen=True, slots=True)
class GlobalUpdate:
    """What one global update changed, for the coverage engine to replay.

    Attributes:
        window_start_before: window start before the update; ``track`` row i is keyframe
            ``window_start_before + i``.
        window_start: the new window start t_sw (keyframes older than it were marginalised).
        track: beliefs of keyframes ``window_start_before .. n - 1`` after the update (before
            marginalisation, so the oldest ones are still the smoothed MAP estimates).
        information_gain_nats: (m,) entropy decrease of each of those poses' position, nats.
    """

    window_start_before: int
    window_start: int
    track: WindowTrack
    information_gain_nats: F64Array

    @property
    def beliefs(self) -> tuple[PoseBelief, ...]:
        """``track`` as one :class:`PoseBelief` per keyframe."""
        return tuple(self.track.belief(i) for i in range(len(self.track)))


def _checked_cov(cov: npt.ArrayLike, what: str) -> F64Array:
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


def _rot(yaw_rad: float) -> F64Array:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def _sqrt_information(cov: F64Array) -> F64Array:
    """Upper-triangular R with Rᵀ R = cov⁻¹ (the whitening GTSAM's Gaussian noise model applies)."""
    out: F64Array = np.linalg.cholesky(np.linalg.inv(cov)).T
    return out


def _pose2(row: F64Array) -> gtsam.Pose2:
    return gtsam.Pose2(float(row[0]), float(row[1]), float(row[2]))


class _Rows:
    """Growable (n, *shape) float64 rows, oldest first (the window's per-keyframe arrays)."""

    def __init__(self, shape: tuple[int, ...], capacity: int = 256) -> None:
        self._a: F64Array = np.zeros((capacity, *shape))
        self.n = 0

    @property
    def a(self) -> F64Array:
        """The rows in use (a view)."""
        return self._a[: self.n]

    def append(self, row: npt.ArrayLike) -> None:
        if self.n == self._a.shape[0]:
            grown = np.zeros((2 * self._a.shape[0], *self._a.shape[1:]))
            grown[: self.n] = self._a[: self.n]
            self._a = grown
        self._a[self.n] = row
        self.n += 1

    def drop_front(self, count: int) -> None:
        self._a[: self.n - count] = self._a[count : self.n]
        self.n -= count


class TrajectorySmoother:
    """MAP smoother over a Pose2 trajectory with an adaptive sliding window and real marginalisation.

    Keyframes are numbered 0, 1, 2, ... for the whole mission. Only keyframes in
    ``[window_start, num_keyframes - 1]`` are kept; older ones live on only in the prior on the window start.

    Concurrency: not thread-safe; owned by the one thread that runs the vehicle's estimator.

    Window cap: the window never holds more than ``cfg.max_window_keyframes`` keyframes. When a new keyframe
    would exceed it, the oldest eighth of the cap is marginalised at once (as a global update marginalises),
    so the cost of a global update stays bounded however long the vehicle goes without a fix or a packet.

    Cost: :meth:`add_odometry` is O(1) (propagates one 3x3 covariance; amortised O(1) for the cap's
    marginalisation). :meth:`optimize` is O(window size): on the chain back-end a compiled Gauss-Newton
    (usually one or two iterations from the previous solution) and one backward pass for every marginal;
    with teammates' poses a GTSAM Levenberg–Marquardt solve and a Bayes-tree marginal for every window pose.
    Marginalising is a partial elimination of the dropped states.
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
            cfg: estimator settings (window threshold, default prior, full-batch switch, window cap).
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
        try:
            pose0 = gtsam.Pose2(east_m, north_m, yaw_rad)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected the prior: {exc}") from exc
        self._start = 0
        # Per window keyframe (row k - window_start): time (s), mean pose (x, y, theta), marginal covariance
        # (3, 3) in Pose2 tangent order (the last global update's marginals, propagated for newer ones), and
        # the odometry that reached it (row 0's is unused): value, covariance, square-root information.
        self._times = _Rows(())
        self._x = _Rows((3,))
        self._covs = _Rows((3, 3))
        self._odo = _Rows((3,))
        self._odo_cov = _Rows((3, 3))
        self._odo_l = _Rows((3, 3))
        self._times.append(float(t0_s))
        self._x.append((pose0.x(), pose0.y(), pose0.theta()))
        self._covs.append(cov0)
        self._odo.append(np.zeros(3))
        self._odo_cov.append(np.eye(3))
        self._odo_l.append(np.eye(3))
        self._last = pose0  # the newest pose, composed as GTSAM composes
        self._fixes: list[tuple[int, float, float, float]] = []  # (keyframe, east, north, sigma)
        # The prior on the window start: R Log(anchor⁻¹ x) - b (square-root information R); until the first
        # marginalisation, the initial prior (mean, covariance).
        self._prior: tuple[F64Array, F64Array, F64Array] = (
            np.array([pose0.x(), pose0.y(), pose0.theta()]), _sqrt_information(cov0), np.zeros(3)
        )
        self._initial_prior: tuple[gtsam.Pose2, F64Array] | None = (pose0, cov0)
        # GTSAM back-end, from the first teammate's pose on: the window's graph and values, and every factor
        # with the keys it touches, in insertion order (marginalisation splits this list).
        self._graph: gtsam.NonlinearFactorGraph | None = None
        self._values: gtsam.Values | None = None
        self._factors: list[tuple[frozenset[int], gtsam.NonlinearFactor]] = []
        # Foreign nodes (teammates' poses at communication times, cooperative estimation): GTSAM key ->
        # the own keyframe they hang on for the window (marginalised with it unless marked live).
        self._foreign: dict[int, int] = {}
        self._live: set[int] = set()
        self._pending = False

    # ------------------------------------------------------------------------------------------ properties

    @property
    def num_keyframes(self) -> int:
        """Number of keyframes since the start of the mission, n (the newest is n - 1)."""
        return self._start + self._x.n

    @property
    def window_start(self) -> int:
        """Oldest keyframe still in the window, t_sw."""
        return self._start

    @property
    def window_size(self) -> int:
        """Number of keyframes in the window."""
        return self._x.n

    @property
    def global_update_pending(self) -> bool:
        """Whether a position fix arrived since the last :meth:`optimize`."""
        return self._pending

    @property
    def uses_graph(self) -> bool:
        """Whether the window is solved by GTSAM (teammates' poses joined it) rather than as a chain."""
        return self._graph is not None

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
        try:
            delta = gtsam.Pose2(odo.dx_m, odo.dy_m, odo.dtheta_rad)
            pose = self._last.compose(delta)
            ad = delta.inverse().AdjointMap()
            if self._graph is not None and self._values is not None:
                factor = gtsam.BetweenFactorPose2(_key(k - 1), _key(k), delta, gtsam.noiseModel.Gaussian.Covariance(q))
                self._graph.add(factor)
                self._values.insert(_key(k), pose)
                self._factors.append((frozenset([_key(k - 1), _key(k)]), factor))
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected odometry to keyframe {k}: {exc}") from exc
        self._times.append(float(odo.t_s))
        self._x.append((pose.x(), pose.y(), pose.theta()))
        self._covs.append(ad @ self._covs.a[-1] @ ad.T + q)
        self._odo.append((delta.x(), delta.y(), delta.theta()))
        self._odo_cov.append(q)
        self._odo_l.append(_sqrt_information(q))
        self._last = pose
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
        if self._graph is not None:
            try:
                factor = _fix_factor(k, fix.east_m, fix.north_m, fix.sigma_m)
                self._graph.add(factor)
            except _GTSAM_ERRORS as exc:
                raise EstimatorError(f"gtsam rejected the position fix on keyframe {k}: {exc}") from exc
            self._factors.append((frozenset([_key(k)]), factor))
        self._fixes.append((int(k), float(fix.east_m), float(fix.north_m), float(fix.sigma_m)))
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
        if key in self._foreign or self.has_node(key):
            raise ValueError(f"foreign node {gtsam.DefaultKeyFormatter(key)} exists")
        self._check_in_window(anchor, "foreign node anchor")
        values = self._to_graph()
        try:
            values.insert(key, pose)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected foreign node {key}: {exc}") from exc
        self._foreign[key] = int(anchor)

    def has_node(self, key: int) -> bool:
        """Whether ``key`` (own or foreign) is a variable of the window."""
        if key in self._foreign:
            return True
        sym = gtsam.Symbol(key)
        return sym.chr() == ord("x") and self._start <= sym.index() < self.num_keyframes

    def set_live_foreign(self, keys: set[int]) -> None:
        """The foreign nodes later factors may still attach to; they survive marginalisation."""
        self._live = {k for k in keys if k in self._foreign}

    def foreign_pose(self, key: int) -> gtsam.Pose2:
        """Current estimate of a foreign node."""
        if key not in self._foreign or self._values is None:
            raise ValueError(f"foreign node {gtsam.DefaultKeyFormatter(key)} is not in the window")
        return self._values.atPose2(key)

    def foreign_nodes(self) -> dict[int, gtsam.Pose2]:
        """Every foreign node still in the window with its current estimate."""
        if self._values is None:
            return {}
        return {k: self._values.atPose2(k) for k in self._foreign}

    def add_factor(self, factor: gtsam.NonlinearFactor) -> None:
        """Add a factor over own keyframes and/or foreign nodes of the window; a global update is pending.

        Raises:
            ValueError: the factor touches a key that is not in the window.
        """
        keys = frozenset(int(k) for k in factor.keys())
        for k in keys:
            if not self.has_node(k):
                raise ValueError(f"factor touches {gtsam.DefaultKeyFormatter(k)}, which is not in the window")
        self._to_graph()
        assert self._graph is not None
        self._graph.add(factor)
        self._factors.append((keys, factor))
        self._pending = True

    def _to_graph(self) -> gtsam.Values:
        """Hand the window to the GTSAM back-end (once): its graph and values, from the chain's state."""
        if self._values is not None:
            return self._values
        graph, values, factors = self._chain_graph()
        self._graph, self._values, self._factors = graph, values, factors
        return values

    def _chain_graph(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, list[tuple[frozenset[int], gtsam.NonlinearFactor]]]:
        """The chain's factors and current estimate as a GTSAM graph (the same costs the chain solves)."""
        try:
            values = gtsam.Values()
            for i in range(self.window_size):
                values.insert(_key(self._start + i), _pose2(self._x.a[i]))
            factors: list[tuple[frozenset[int], gtsam.NonlinearFactor]] = []
            k0 = _key(self._start)
            if self._initial_prior is not None:
                pose0, cov0 = self._initial_prior
                prior: gtsam.NonlinearFactor = gtsam.PriorFactorPose2(k0, pose0, gtsam.noiseModel.Gaussian.Covariance(cov0))
            else:
                anchor, r, b = self._prior
                at = gtsam.Values()
                at.insert(k0, _pose2(anchor))
                prior = gtsam.LinearContainerFactor(gtsam.JacobianFactor(k0, r, b, gtsam.noiseModel.Unit.Create(3)), at)
            factors.append((frozenset([k0]), prior))
            for i in range(1, self.window_size):
                k = self._start + i
                d = self._odo.a[i]
                noise = gtsam.noiseModel.Gaussian.Covariance(self._odo_cov.a[i].copy())
                factors.append((frozenset([_key(k - 1), _key(k)]), gtsam.BetweenFactorPose2(_key(k - 1), _key(k), _pose2(d), noise)))
            for k, e, n, s in self._fixes:
                factors.append((frozenset([_key(k)]), _fix_factor(k, e, n, s)))
            graph = gtsam.NonlinearFactorGraph()
            for _, f in factors:
                graph.add(f)
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected the window's factors: {exc}") from exc
        return graph, values, factors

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
            EstimatorError: the solve failed or produced a non-finite estimate. A failed solve leaves the
                smoother as it was, with the fix still pending.
        """
        if not self._pending:
            return None
        start_before, n = self._start, self.num_keyframes
        covs_before = self._covs.a.copy()
        x, covs_after = self._solve() if self._graph is not None else self._solve_chain()
        if not (np.all(np.isfinite(covs_after)) and np.all(np.isfinite(x))):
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

        self._x.a[:] = x
        self._covs.a[:] = covs_after
        self._last = _pose2(x[-1])
        self._pending = False
        track = self.track(start_before, n)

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
        return GlobalUpdate(window_start_before=start_before, window_start=t_sw, track=track, information_gain_nats=gain)

    def _fix_arrays(self) -> tuple[npt.NDArray[np.int64], F64Array, F64Array]:
        """The window's fixes: (window row, (east, north), sigma)."""
        m = len(self._fixes)
        idx = np.array([k - self._start for k, _, _, _ in self._fixes], dtype=np.int64).reshape(m)
        z = np.array([(e, n) for _, e, n, _ in self._fixes], dtype=np.float64).reshape(m, 2)
        s = np.array([sg for _, _, _, sg in self._fixes], dtype=np.float64).reshape(m)
        return idx, z, s

    def _solve_chain(self) -> tuple[F64Array, F64Array]:
        """Gauss-Newton on the chain from the current estimate; (poses (m, 3), marginals (m, 3, 3))."""
        m = self.window_size
        x = np.ascontiguousarray(self._x.a.copy())
        covs = np.empty((m, 3, 3))
        fi, fz, fs = self._fix_arrays()
        anchor, r, b = self._prior
        its = _chain_solve(
            x, m, np.ascontiguousarray(self._odo.a), np.ascontiguousarray(self._odo_l.a), fi, fz, fs, anchor, r, b,
            self._initial_prior is None, covs, _GN_MAX_ITERATIONS, _GN_STEP_TOL,
        )
        if its < 0:
            raise EstimatorError(f"window solve over keyframes {self._start}..{self.num_keyframes - 1} diverged")
        return x, covs

    def _solve(self) -> tuple[F64Array, F64Array]:
        """Levenberg-Marquardt and every window pose's marginal with GTSAM (teammates' poses in the graph)."""
        assert self._graph is not None and self._values is not None
        start, n = self._start, self.num_keyframes
        keys = [_key(k) for k in range(start, n)]
        try:
            params = gtsam.LevenbergMarquardtParams()
            params.setRelativeErrorTol(_LM_RELATIVE_TOL)
            params.setAbsoluteErrorTol(_LM_ABSOLUTE_TOL)
            params.setMaxIterations(_LM_MAX_ITERATIONS)
            result = gtsam.LevenbergMarquardtOptimizer(self._graph, self._values, params).optimize()
            marginals = gtsam.Marginals(self._graph, result)
            covs = np.array([marginals.marginalCovariance(key) for key in keys])
            poses = [result.atPose2(key) for key in keys]
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"window solve over keyframes {start}..{n - 1} failed: {exc}") from exc
        self._values = result
        return np.array([(p.x(), p.y(), p.theta()) for p in poses]), covs

    def _marginalize_before(self, t_sw: int) -> None:
        """Marginalise keyframes ``window_start .. t_sw - 1`` (and the foreign nodes hanging on them).

        Linearises the factors touching the dropped states at the current estimate and eliminates those
        states (Schur complement); what remains is one Gaussian factor over ``t_sw`` and the live foreign
        nodes those factors reach (the joint prior over every vehicle).
        """
        drop = t_sw - self._start
        if self._graph is None:
            fi, fz, fs = self._fix_arrays()
            anchor, r, b = self._prior
            lam, grad = _chain_marginal_prior(
                np.ascontiguousarray(self._x.a), drop, np.ascontiguousarray(self._odo.a),
                np.ascontiguousarray(self._odo_l.a), fi, fz, fs, anchor, r, b, self._initial_prior is None,
            )
            try:
                r_new: F64Array = np.asarray(np.linalg.cholesky(lam).T, dtype=np.float64)  # Rᵀ R = Λ
            except np.linalg.LinAlgError as exc:
                raise EstimatorError(f"marginalising keyframes {self._start}..{t_sw - 1} left no prior on {t_sw}") from exc
            # ½ ‖R δ − b‖² = ½ δᵀ Λ δ + gᵀ δ + const: b = −R⁻ᵀ g.
            b_new: F64Array = np.asarray(np.linalg.solve(r_new.T, -grad), dtype=np.float64)
            self._prior = (self._x.a[drop].copy(), r_new, b_new)
            self._initial_prior = None
        else:
            self._marginalize_graph(t_sw)
        self._fixes = [f for f in self._fixes if f[0] >= t_sw]
        for rows in (self._times, self._x, self._covs, self._odo, self._odo_cov, self._odo_l):
            rows.drop_front(drop)
        self._start = t_sw

    def _marginalize_graph(self, t_sw: int) -> None:
        """:meth:`_marginalize_before` on the GTSAM back-end: a partial multifrontal elimination."""
        assert self._values is not None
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
        self._graph = graph
        self._factors = priors + kept
        for k in dropped:
            self._foreign.pop(k, None)
        for k in self._foreign:  # live nodes older than the window now hang on its start
            self._foreign[k] = max(self._foreign[k], t_sw)

    # ------------------------------------------------------------------------------------------ queries

    def belief(self, k: int) -> PoseBelief:
        """Gaussian belief of keyframe ``k`` in the window, position covariance in the (east, north) frame.

        Raises:
            ValueError: ``k`` is not in the window.
        """
        i = self._check_in_window(k, "belief")
        x = self._x.a[i]
        yaw = float(x[2])
        # GTSAM's Pose2 marginal is in the body tangent frame (x = x_hat * Exp(xi)); the position part of xi
        # maps to the world as R(yaw) xi_xy, so Σ_en = R Σ_xy Rᵀ.
        r = _rot(yaw)
        cov_en = r @ self._covs.a[i][:2, :2] @ r.T
        cov_en = 0.5 * (cov_en + cov_en.T)
        cov_en.flags.writeable = False
        return PoseBelief(t_s=float(self._times.a[i]), east_m=float(x[0]), north_m=float(x[1]), yaw_rad=yaw, cov_en_m2=cov_en)

    def track(self, k0: int, k1: int) -> WindowTrack:
        """Beliefs of keyframes ``k0 .. k1 - 1`` (in the window) as arrays, position covariance (east, north).

        Raises:
            ValueError: a keyframe is not in the window.
        """
        i0 = self._check_in_window(k0, "track")
        i1 = self._check_in_window(k1 - 1, "track") + 1
        x = self._x.a[i0:i1]
        c = self._covs.a[i0:i1]
        cs, sn = np.cos(x[:, 2]), np.sin(x[:, 2])
        a, b, d = c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]
        # R Σ Rᵀ with R = [[c, -s], [s, c]], written out.
        ee = cs * cs * a - 2.0 * cs * sn * b + sn * sn * d
        en = cs * sn * (a - d) + (cs * cs - sn * sn) * b
        nn = sn * sn * a + 2.0 * cs * sn * b + cs * cs * d
        return WindowTrack(self._times.a[i0:i1].copy(), x[:, 0].copy(), x[:, 1].copy(), x[:, 2].copy(), np.stack([ee, en, nn], axis=1))

    def cov_pose(self, k: int) -> F64Array:
        """(3, 3) marginal covariance of keyframe ``k``, Pose2 tangent order (x, y, theta), body frame.

        Raises:
            ValueError: ``k`` is not in the window.
        """
        return self._covs.a[self._check_in_window(k, "cov_pose")].copy()

    def joint_position_cov(self, keys: list[int]) -> F64Array:
        """(2m, 2m) joint covariance of the positions of ``keys`` (own or foreign), local (east, north) frame.

        Solved from the window's graph at the current estimate (a full marginal computation: for tests and
        diagnostics, not for every keyframe).

        Raises:
            ValueError: a key is not in the window.
            EstimatorError: GTSAM failed.
        """
        for k in keys:
            if not self.has_node(k):
                raise ValueError(f"joint_position_cov: {gtsam.DefaultKeyFormatter(k)} is not in the window")
        if self._graph is not None and self._values is not None:
            graph, values = self._graph, self._values
        else:
            graph, values, _ = self._chain_graph()
        m = len(keys)
        out: F64Array = np.zeros((2 * m, 2 * m))
        try:
            joint = gtsam.Marginals(graph, values).jointMarginalCovariance(gtsam.KeyVector(keys))
            rots = [_rot(values.atPose2(k).theta()) for k in keys]
            for i, ki in enumerate(keys):
                for j, kj in enumerate(keys):
                    block = np.asarray(joint.at(ki, kj))[:2, :2]
                    out[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = rots[i] @ block @ rots[j].T
        except _GTSAM_ERRORS as exc:
            raise EstimatorError(f"joint marginal of {m} poses failed: {exc}") from exc
        return 0.5 * (out + out.T)

    def trace_position_cov(self, k: int) -> float:
        """Trace of keyframe ``k``'s position covariance (m²); the same in body and world frames."""
        c = self._covs.a[self._check_in_window(k, "trace_position_cov")]
        return float(c[0, 0] + c[1, 1])

    def _check_in_window(self, k: int, what: str) -> int:
        """Index of keyframe ``k`` in the window lists, or ValueError."""
        n = self.num_keyframes
        if not isinstance(k, int | np.integer) or not self._start <= k < n:
            raise ValueError(f"{what}: keyframe {k!r} is not in the window [{self._start}, {n - 1}]")
        return int(k) - self._start


def _fix_factor(k: int, east_m: float, north_m: float, sigma_m: float) -> gtsam.NonlinearFactor:
    return gtsam.PoseTranslationPrior2D(_key(k), np.array([east_m, north_m]), gtsam.noiseModel.Isotropic.Sigma(2, sigma_m))



def _load_kernels() -> None:
    """Solve and marginalise a two-pose chain once, so that a process loads the compiled code when it
    imports this module rather than at its first global update."""
    odo = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    eye = np.stack([np.eye(3), np.eye(3)])
    x = odo.copy()
    none_i, none_z, none_s = np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros(0)
    _chain_solve(x, 2, odo, eye, none_i, none_z, none_s, np.zeros(3), np.eye(3), np.zeros(3), False, np.empty((2, 3, 3)), 5, 1e-9)
    _chain_marginal_prior(x, 1, odo, eye, none_i, none_z, none_s, np.zeros(3), np.eye(3), np.zeros(3), False)


# ------------------------------------------------------------------------------------------ chain kernels
#
# The window as a chain: poses 0..m-1 (window order), a prior on pose 0 (R Log(anchor⁻¹ x) - b, GTSAM's
# LinearContainerFactor or PriorFactorPose2), an odometry factor between each pose and the previous one
# (BetweenFactorPose2: Log(z⁻¹ x_{i-1}⁻¹ x_i) whitened by L, Lᵀ L = Q⁻¹), and position fixes
# (PoseTranslationPrior2D: (t_i - z) / sigma). Tangent vectors are GTSAM's: right perturbations in the
# Expmap chart, so the Gauss-Newton solution and the marginals are those GTSAM computes on the same graph.
# The normal equations are block tridiagonal (3x3 blocks): one forward elimination and one back
# substitution per iteration, and the marginals of every pose from the same elimination.


@njit(cache=True, nogil=True)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def _se2_log(x: float, y: float, th: float) -> tuple[float, float, float]:
    """Pose2::Logmap."""
    if abs(th) < 1e-10:
        return x, y, th
    c1 = math.cos(th) - 1.0
    s = math.sin(th)
    det = c1 * c1 + s * s
    return (s * x - c1 * y) * th / det, (c1 * x + s * y) * th / det, th


@njit(cache=True, nogil=True)
def _se2_exp(v1: float, v2: float, w: float) -> tuple[float, float, float]:
    """Pose2::Expmap."""
    if abs(w) < 1e-10:
        return v1, v2, w
    s, c = math.sin(w), math.cos(w)
    return (s * v1 - (1.0 - c) * v2) / w, ((1.0 - c) * v1 + s * v2) / w, w


@njit(cache=True, nogil=True)
def _between(ax: float, ay: float, at: float, bx: float, by: float, bt: float) -> tuple[float, float, float]:
    """a⁻¹ b."""
    c, s = math.cos(at), math.sin(at)
    dx, dy = bx - ax, by - ay
    return c * dx + s * dy, -s * dx + c * dy, _wrap(bt - at)


@njit(cache=True, nogil=True)
def _compose(ax: float, ay: float, at: float, bx: float, by: float, bt: float) -> tuple[float, float, float]:
    """a ∘ b."""
    c, s = math.cos(at), math.sin(at)
    return ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt)


@njit(cache=True, nogil=True)
def _log_derivative(v1: float, v2: float, w: float, out: npt.NDArray[np.float64]) -> None:
    """Pose2::LogmapDerivative at (v1, v2, w): the inverse right Jacobian, into ``out`` (3, 3)."""
    out[:] = 0.0
    out[2, 2] = 1.0
    if abs(w) > 1e-5:
        hc = 0.5 * math.sin(w) / (1.0 - math.cos(w))
        out[0, 0] = w * hc
        out[0, 1] = -0.5 * w
        out[0, 2] = v1 / w - v1 * hc + 0.5 * v2
        out[1, 0] = 0.5 * w
        out[1, 1] = w * hc
        out[1, 2] = v2 / w - 0.5 * v1 - v2 * hc
    else:
        out[0, 0] = 1.0
        out[1, 1] = 1.0
        out[0, 2] = 0.5 * v2
        out[1, 2] = -0.5 * v1


@njit(cache=True, nogil=True)
def _inv3(a: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """Inverse of a 3x3 matrix by its adjugate."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv


@njit(cache=True, nogil=True, inline="always")
def _acc_tn(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """out += aᵀ b (3x3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] += a[0, i] * b[0, j] + a[1, i] * b[1, j] + a[2, i] * b[2, j]


@njit(cache=True, nogil=True, inline="always")
def _mm(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """out = a b (3x3; out distinct from a and b)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True, nogil=True, inline="always")
def _mv(a: npt.NDArray[np.float64], v: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """out = a v (3x3 by 3; out distinct from v)."""
    for i in range(3):
        out[i] = a[i, 0] * v[0] + a[i, 1] * v[1] + a[i, 2] * v[2]


@njit(cache=True, nogil=True)
def _linearize(
    x: npt.NDArray[np.float64], m: int, odo: npt.NDArray[np.float64], odo_l: npt.NDArray[np.float64],
    fix_i: npt.NDArray[np.int64], fix_z: npt.NDArray[np.float64], fix_s: npt.NDArray[np.float64],
    anchor: npt.NDArray[np.float64], prior_r: npt.NDArray[np.float64], prior_b: npt.NDArray[np.float64],
    prior_linear: bool, d: npt.NDArray[np.float64], b: npt.NDArray[np.float64], g: npt.NDArray[np.float64],
    build: bool,
) -> float:
    """Cost ½ Σ ‖whitened error‖² of poses x[:m]; with ``build``, the normal equations into d (m, 3, 3)
    diagonal blocks, b (m - 1, 3, 3) blocks (i, i + 1), g (m, 3) gradient.

    A marginal prior (``prior_linear``) is linear in the local coordinates with Jacobian R, as GTSAM's
    LinearContainerFactor linearises; the initial prior is a PriorFactorPose2 (Jacobian R Log'(...)).
    """
    if build:
        d[:m] = 0.0
        b[: max(m - 1, 0)] = 0.0
        g[:m] = 0.0
    jr = np.zeros((3, 3))
    h1 = np.zeros((3, 3))
    h2 = np.zeros((3, 3))
    ad = np.zeros((3, 3))
    ad[2, 2] = 1.0
    e = np.zeros(3)
    cost = 0.0
    # Prior on pose 0.
    p = _between(anchor[0], anchor[1], anchor[2], x[0, 0], x[0, 1], x[0, 2])
    v = _se2_log(p[0], p[1], p[2])
    _log_derivative(v[0], v[1], v[2], jr)
    for r in range(3):
        e[r] = prior_r[r, 0] * v[0] + prior_r[r, 1] * v[1] + prior_r[r, 2] * v[2] - prior_b[r]
        cost += 0.5 * e[r] * e[r]
    if build:
        if prior_linear:
            h1[:] = prior_r
        else:
            _mm(prior_r, jr, h1)
        _acc_tn(h1, h1, d[0])
        for r in range(3):
            g[0, r] += h1[0, r] * e[0] + h1[1, r] * e[1] + h1[2, r] * e[2]
    for i in range(1, m):
        hx = _between(x[i - 1, 0], x[i - 1, 1], x[i - 1, 2], x[i, 0], x[i, 1], x[i, 2])
        rz = _between(odo[i, 0], odo[i, 1], odo[i, 2], hx[0], hx[1], hx[2])
        v = _se2_log(rz[0], rz[1], rz[2])
        li = odo_l[i]
        for r in range(3):
            e[r] = li[r, 0] * v[0] + li[r, 1] * v[1] + li[r, 2] * v[2]
            cost += 0.5 * e[r] * e[r]
        if not build:
            continue
        _log_derivative(v[0], v[1], v[2], jr)
        _mm(li, jr, h2)
        # Ad(h⁻¹) for h = x_{i-1}⁻¹ x_i: h⁻¹ = (R_hᵀ, -R_hᵀ t_h, -θ_h).
        c, s = math.cos(hx[2]), math.sin(hx[2])
        ix, iy = -(c * hx[0] + s * hx[1]), -(-s * hx[0] + c * hx[1])
        ad[0, 0], ad[0, 1], ad[0, 2] = c, s, iy
        ad[1, 0], ad[1, 1], ad[1, 2] = -s, c, -ix
        _mm(h2, ad, h1)
        for r in range(3):
            for q in range(3):
                h1[r, q] = -h1[r, q]
        _acc_tn(h1, h1, d[i - 1])
        _acc_tn(h2, h2, d[i])
        _acc_tn(h1, h2, b[i - 1])
        for r in range(3):
            g[i - 1, r] += h1[0, r] * e[0] + h1[1, r] * e[1] + h1[2, r] * e[2]
            g[i, r] += h2[0, r] * e[0] + h2[1, r] * e[1] + h2[2, r] * e[2]
    for f in range(fix_i.shape[0]):
        i = fix_i[f]
        if i < 0 or i >= m:
            continue
        inv_s = 1.0 / fix_s[f]
        ex, ey = (x[i, 0] - fix_z[f, 0]) * inv_s, (x[i, 1] - fix_z[f, 1]) * inv_s
        cost += 0.5 * (ex * ex + ey * ey)
        if build:
            c, s = math.cos(x[i, 2]) * inv_s, math.sin(x[i, 2]) * inv_s
            # H = [R / sigma, 0]: HᵀH = diag(I / sigma², 0), Hᵀ e = Rᵀ e / sigma.
            d[i, 0, 0] += inv_s * inv_s
            d[i, 1, 1] += inv_s * inv_s
            g[i, 0] += c * ex + s * ey
            g[i, 1] += -s * ex + c * ey
    return cost


@njit(cache=True, nogil=True)
def _eliminate(
    d: npt.NDArray[np.float64], b: npt.NDArray[np.float64], g: npt.NDArray[np.float64], m: int,
    s_inv: npt.NDArray[np.float64], y: npt.NDArray[np.float64],
) -> None:
    """Forward elimination of the block tridiagonal system: s_inv[i] the inverse Schur complement of pose i
    after poses < i, y[i] its reduced gradient."""
    s = np.empty((3, 3))
    lam = np.empty((3, 3))
    tmp = np.empty((3, 3))
    v = np.empty(3)
    _inv3(d[0], s_inv[0])
    y[0] = g[0]
    for i in range(1, m):
        lam[:] = 0.0
        _acc_tn(b[i - 1], s_inv[i - 1], lam)  # bᵀ S⁻¹ (S⁻¹ symmetric)
        _mm(lam, b[i - 1], tmp)
        for r in range(3):
            for q in range(3):
                s[r, q] = d[i, r, q] - tmp[r, q]
        _inv3(s, s_inv[i])
        _mv(lam, y[i - 1], v)
        for r in range(3):
            y[i, r] = g[i, r] - v[r]


@njit(cache=True, nogil=True)
def _solve_step(
    d: npt.NDArray[np.float64], b: npt.NDArray[np.float64], g: npt.NDArray[np.float64], m: int,
    s_inv: npt.NDArray[np.float64], y: npt.NDArray[np.float64], delta: npt.NDArray[np.float64],
) -> None:
    """delta (m, 3) = -H⁻¹ g."""
    _eliminate(d, b, g, m, s_inv, y)
    v = np.empty(3)
    w = np.empty(3)
    _mv(s_inv[m - 1], y[m - 1], v)
    delta[m - 1] = -v
    for i in range(m - 2, -1, -1):
        _mv(b[i], delta[i + 1], w)
        for r in range(3):
            w[r] += y[i, r]
        _mv(s_inv[i], w, v)
        delta[i] = -v


@njit(cache=True, nogil=True)
def _retract(
    x: npt.NDArray[np.float64], delta: npt.NDArray[np.float64], step: float, m: int, out: npt.NDArray[np.float64]
) -> None:
    """out = x ∘ Exp(step delta), pose by pose."""
    for i in range(m):
        v = _se2_exp(step * delta[i, 0], step * delta[i, 1], step * delta[i, 2])
        p = _compose(x[i, 0], x[i, 1], x[i, 2], v[0], v[1], v[2])
        out[i, 0], out[i, 1], out[i, 2] = p[0], p[1], p[2]


@njit(cache=True, nogil=True)
def _chain_solve(
    x: npt.NDArray[np.float64], m: int, odo: npt.NDArray[np.float64], odo_l: npt.NDArray[np.float64],
    fix_i: npt.NDArray[np.int64], fix_z: npt.NDArray[np.float64], fix_s: npt.NDArray[np.float64],
    anchor: npt.NDArray[np.float64], prior_r: npt.NDArray[np.float64], prior_b: npt.NDArray[np.float64],
    prior_linear: bool, covs: npt.NDArray[np.float64], max_iterations: int, tol: float,
) -> int:
    """Gauss-Newton (halving a step that raises the cost) on poses x[:m] in place, then every marginal
    covariance into covs[:m] at the solution. Returns the iterations run (-1 if the cost went non-finite)."""
    d = np.empty((m, 3, 3))
    b = np.empty((max(m - 1, 1), 3, 3))
    g = np.empty((m, 3))
    s_inv = np.empty((m, 3, 3))
    y = np.empty((m, 3))
    delta = np.empty((m, 3))
    trial = np.empty((m, 3))
    it = 0
    cost = _linearize(x, m, odo, odo_l, fix_i, fix_z, fix_s, anchor, prior_r, prior_b, prior_linear, d, b, g, True)
    while it < max_iterations:
        it += 1
        _solve_step(d, b, g, m, s_inv, y, delta)
        step = 1.0
        new_cost = math.inf
        for _ in range(30):
            _retract(x, delta, step, m, trial)
            new_cost = _linearize(trial, m, odo, odo_l, fix_i, fix_z, fix_s, anchor, prior_r, prior_b, prior_linear, d, b, g, False)
            if new_cost <= cost or not math.isfinite(new_cost):
                break
            step *= 0.5
        if not math.isfinite(new_cost):
            return -1
        if new_cost > cost:  # no step lowers the cost: at the minimum to round-off
            break
        x[:m] = trial
        small = np.max(np.abs(delta)) * step < tol
        converged = cost - new_cost <= 1e-12 * cost + 1e-15
        cost = _linearize(x, m, odo, odo_l, fix_i, fix_z, fix_s, anchor, prior_r, prior_b, prior_linear, d, b, g, True)
        if small or converged:
            break
    _eliminate(d, b, g, m, s_inv, y)
    covs[m - 1] = s_inv[m - 1]
    gain = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(m - 2, -1, -1):
        _mm(s_inv[i], b[i], gain)
        _mm(gain, covs[i + 1], tmp)
        for r in range(3):
            for q in range(3):
                covs[i, r, q] = s_inv[i, r, q] + tmp[r, 0] * gain[q, 0] + tmp[r, 1] * gain[q, 1] + tmp[r, 2] * gain[q, 2]
        for r in range(3):
            for q in range(r + 1, 3):
                a = 0.5 * (covs[i, r, q] + covs[i, q, r])
                covs[i, r, q] = a
                covs[i, q, r] = a
    return it


@njit(cache=True, nogil=True)
def _chain_marginal_prior(
    x: npt.NDArray[np.float64], t: int, odo: npt.NDArray[np.float64], odo_l: npt.NDArray[np.float64],
    fix_i: npt.NDArray[np.int64], fix_z: npt.NDArray[np.float64], fix_s: npt.NDArray[np.float64],
    anchor: npt.NDArray[np.float64], prior_r: npt.NDArray[np.float64], prior_b: npt.NDArray[np.float64],
    prior_linear: bool,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Eliminate poses 0..t-1 (the factors that touch them, linearised at x): the Gaussian left on pose t,
    as (information (3, 3), gradient (3,)) of ½ δᵀ Λ δ + gᵀ δ in pose t's tangent space at x[t]."""
    m = t + 1
    d = np.empty((m, 3, 3))
    b = np.empty((max(m - 1, 1), 3, 3))
    g = np.empty((m, 3))
    # Fixes on pose t stay in the window: leave them out.
    keep = fix_i < t
    _linearize(x, m, odo, odo_l, fix_i[keep], fix_z[keep], fix_s[keep], anchor, prior_r, prior_b, prior_linear, d, b, g, True)
    s_inv = np.empty((m, 3, 3))
    y = np.empty((m, 3))
    _eliminate(d, b, g, m, s_inv, y)
    lam = np.empty((3, 3))
    _inv3(s_inv[t], lam)
    return 0.5 * (lam + lam.T), y[t].copy()


_load_kernels()
