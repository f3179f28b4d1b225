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
O(window) with a small constant, and marginalising is one partial elimination of the chain
(:mod:`vehicle_agent.chain_solver`). Once a teammate's pose joins (cooperative estimation), the window is
handed to GTSAM as a factor graph (:mod:`vehicle_agent.window_graph`) and solved by Levenberg-Marquardt
with ``gtsam.Marginals``.

Frames and conventions: the local frame is x east, y north (metres); yaw is GTSAM's Pose2 theta,
counter-clockwise from east. Covariances returned by :meth:`TrajectorySmoother.cov_pose` are in GTSAM's
Pose2 tangent order (x, y, theta) in the *body* frame of the pose (right perturbation
``x = x_hat * Exp(xi)``); :class:`~vehicle_agent.beliefs.PoseBelief` carries the position block rotated into
the local (east, north) frame.
"""

from __future__ import annotations

import logging
import math
from typing import Final

import gtsam
import numpy as np
import numpy.typing as npt

from fleet.config import EstimatorConfig
from fleet.errors import EstimatorError, NonFiniteReading
from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix
from vehicle_agent.chain_solver import chain_marginal_prior, chain_solve, load_kernels
from vehicle_agent.window_graph import (
    GTSAM_ERRORS,
    WindowGraph,
    chain_graph,
    fix_factor,
    joint_position_cov,
    pose2,
    rot,
)
from vehicle_agent.window_graph import key as _key
from vehicle_agent.window_track import GlobalUpdate, WindowTrack

__all__ = ["GlobalUpdate", "TrajectorySmoother", "WindowTrack"]

_log = logging.getLogger(__name__)

_GN_STEP_TOL: Final = 1e-10  # chain back-end: converged when no pose moves more than this (m, rad)
_GN_MAX_ITERATIONS: Final = 50

F64Array = npt.NDArray[np.float64]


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


def _upper_factor(lam: F64Array) -> F64Array:
    """Upper-triangular R with Rᵀ R = ``lam``, in C order: the layout the solver's kernels are compiled for
    (``load_kernels``); a transposed factor would be F order, a second signature compiled mid-mission.

    Raises:
        numpy.linalg.LinAlgError: ``lam`` is not positive definite.
    """
    out: F64Array = np.ascontiguousarray(np.linalg.cholesky(lam).T, dtype=np.float64)
    return out


def _sqrt_information(cov: F64Array) -> F64Array:
    """Upper-triangular R with Rᵀ R = cov⁻¹ (the whitening GTSAM's Gaussian noise model applies)."""
    return _upper_factor(np.asarray(np.linalg.inv(cov), dtype=np.float64))


def _det2(covs: F64Array) -> F64Array:
    """Determinants of the (n, 3, 3) covariances' 2x2 position blocks, ad − bc (a fifteenth of the time
    ``np.linalg.det`` takes over a window, the same values within rounding)."""
    out: F64Array = covs[:, 0, 0] * covs[:, 1, 1] - covs[:, 0, 1] * covs[:, 1, 0]
    return out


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
        except GTSAM_ERRORS as exc:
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
        # The last odometry covariance as given, checked, and its square-root information: a vehicle's
        # odometry covariance is most often the same from keyframe to keyframe, and checking and factoring it
        # again cost more than the rest of add_odometry.
        self._odo_memo: tuple[bytes, F64Array, F64Array] | None = None
        # The last belief asked for (keyframe, belief): the newest keyframe's is asked for several times a
        # keyframe (guidance, coverage, telemetry). Forgotten whenever the window's estimate or rows change.
        self._belief_memo: tuple[int, PoseBelief] | None = None
        self._fixes: list[tuple[int, float, float, float]] = []  # (keyframe, east, north, sigma)
        # The prior on the window start: R Log(anchor⁻¹ x) - b (square-root information R); until the first
        # marginalisation, the initial prior (mean, covariance).
        self._prior: tuple[F64Array, F64Array, F64Array] = (
            np.array([pose0.x(), pose0.y(), pose0.theta()]), _sqrt_information(cov0), np.zeros(3)
        )
        self._initial_prior: tuple[gtsam.Pose2, F64Array] | None = (pose0, cov0)
        # GTSAM back-end, from the first teammate's pose on (cooperative estimation).
        self._graph: WindowGraph | None = None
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
        q, q_l = self._odometry_noise(odo.cov)
        k = self.num_keyframes
        try:
            delta = gtsam.Pose2(odo.dx_m, odo.dy_m, odo.dtheta_rad)
            pose = self._last.compose(delta)
            ad = delta.inverse().AdjointMap()
            if self._graph is not None:
                self._graph.add_odometry(k, delta, q, pose)
        except GTSAM_ERRORS as exc:
            raise EstimatorError(f"gtsam rejected odometry to keyframe {k}: {exc}") from exc
        self._times.append(float(odo.t_s))
        self._x.append((pose.x(), pose.y(), pose.theta()))
        self._covs.append(ad @ self._covs.a[-1] @ ad.T + q)
        self._odo.append((delta.x(), delta.y(), delta.theta()))
        self._odo_cov.append(q)
        self._odo_l.append(q_l)
        self._last = pose
        cap = self._cfg.max_window_keyframes
        if not self._cfg.full_batch and self.window_size > cap:
            self._marginalize_before(self.num_keyframes - (cap - cap // 8))
        return k

    def _odometry_noise(self, cov: npt.ArrayLike) -> tuple[F64Array, F64Array]:
        """The checked covariance (:func:`_checked_cov`) and its square-root information, from the memo when
        ``cov`` is bit for bit the last one given."""
        raw = np.asarray(cov, dtype=np.float64)
        key = raw.tobytes() if raw.shape == (3, 3) else b""
        memo = self._odo_memo
        if memo is not None and memo[0] == key:
            return memo[1], memo[2]
        q = _checked_cov(raw, "odometry")
        q_l = _sqrt_information(q)
        q.flags.writeable = False
        q_l.flags.writeable = False
        self._odo_memo = (key, q, q_l)
        return q, q_l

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
                self._graph.add(frozenset([_key(k)]), fix_factor(k, fix.east_m, fix.north_m, fix.sigma_m))
            except GTSAM_ERRORS as exc:
                raise EstimatorError(f"gtsam rejected the position fix on keyframe {k}: {exc}") from exc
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
        if self.has_node(key):
            raise ValueError(f"foreign node {gtsam.DefaultKeyFormatter(key)} exists")
        self._check_in_window(anchor, "foreign node anchor")
        self._to_graph().add_foreign_node(key, pose, anchor)

    def has_node(self, key: int) -> bool:
        """Whether ``key`` (own or foreign) is a variable of the window."""
        if self._graph is not None and key in self._graph.foreign:
            return True
        sym = gtsam.Symbol(key)
        return sym.chr() == ord("x") and self._start <= sym.index() < self.num_keyframes

    def set_live_foreign(self, keys: set[int]) -> None:
        """The foreign nodes later factors may still attach to; they survive marginalisation."""
        if self._graph is not None:
            self._graph.live = {k for k in keys if k in self._graph.foreign}

    def foreign_pose(self, key: int) -> gtsam.Pose2:
        """Current estimate of a foreign node."""
        if self._graph is None or key not in self._graph.foreign:
            raise ValueError(f"foreign node {gtsam.DefaultKeyFormatter(key)} is not in the window")
        return self._graph.values.atPose2(key)

    def foreign_nodes(self) -> dict[int, gtsam.Pose2]:
        """Every foreign node still in the window with its current estimate."""
        if self._graph is None:
            return {}
        return {k: self._graph.values.atPose2(k) for k in self._graph.foreign}

    def add_factor(self, factor: gtsam.NonlinearFactor) -> None:
        """Add a factor over own keyframes and/or foreign nodes of the window; a global update is pending.

        Raises:
            ValueError: the factor touches a key that is not in the window.
        """
        keys = frozenset(int(k) for k in factor.keys())
        for k in keys:
            if not self.has_node(k):
                raise ValueError(f"factor touches {gtsam.DefaultKeyFormatter(k)}, which is not in the window")
        self._to_graph().add(keys, factor)
        self._pending = True

    def _to_graph(self) -> WindowGraph:
        """Hand the window to the GTSAM back-end (once): its graph and values, from the chain's state."""
        if self._graph is None:
            self._graph = self._chain_graph()
        return self._graph

    def _chain_graph(self) -> WindowGraph:
        """The chain's factors and current estimate as a GTSAM graph (the same costs the chain solves)."""
        return chain_graph(self._start, self._x.a, self._odo.a, self._odo_cov.a, self._fixes, self._prior, self._initial_prior)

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
        if self._graph is not None:
            x, covs_after = self._graph.solve(start_before, n)
        else:
            x, covs_after = self._solve_chain()
        if not (np.all(np.isfinite(covs_after)) and np.all(np.isfinite(x))):
            raise EstimatorError(f"window solve over keyframes {start_before}..{n - 1} is not finite")

        # Information gain per pose. The paper's eq. 37 thresholds the *difference* of covariance
        # determinants, ½(|Σ_{t'|t-1}| − |Σ_{t'|t}|) > ε₂, which depends on units; we use the exact Gaussian
        # entropy difference of its eq. 36, H_before − H_after = ½ ln(|Σ_before| / |Σ_after|), which is
        # scale-free. Only the 2x2 position block counts; a rotation to the world frame leaves its
        # determinant unchanged, so the body-frame block serves.
        det_before = _det2(covs_before)
        det_after = _det2(covs_after)
        if np.any(det_after <= 0) or np.any(det_before <= 0):
            raise EstimatorError(f"window marginals over keyframes {start_before}..{n - 1} are degenerate")
        gain = 0.5 * np.log(det_before / det_after)

        self._x.a[:] = x
        self._covs.a[:] = covs_after
        self._belief_memo = None
        self._last = pose2(x[-1])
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
        its = chain_solve(
            x, m, np.ascontiguousarray(self._odo.a), np.ascontiguousarray(self._odo_l.a), fi, fz, fs, anchor, r, b,
            self._initial_prior is None, covs, _GN_MAX_ITERATIONS, _GN_STEP_TOL,
        )
        if its < 0:
            raise EstimatorError(f"window solve over keyframes {self._start}..{self.num_keyframes - 1} diverged")
        return x, covs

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
            lam, grad = chain_marginal_prior(
                np.ascontiguousarray(self._x.a), drop, np.ascontiguousarray(self._odo.a),
                np.ascontiguousarray(self._odo_l.a), fi, fz, fs, anchor, r, b, self._initial_prior is None,
            )
            try:
                r_new = _upper_factor(lam)  # Rᵀ R = Λ
            except np.linalg.LinAlgError as exc:
                raise EstimatorError(f"marginalising keyframes {self._start}..{t_sw - 1} left no prior on {t_sw}") from exc
            # ½ ‖R δ − b‖² = ½ δᵀ Λ δ + gᵀ δ + const: b = −R⁻ᵀ g.
            b_new: F64Array = np.asarray(np.linalg.solve(r_new.T, -grad), dtype=np.float64)
            self._prior = (self._x.a[drop].copy(), r_new, b_new)
            self._initial_prior = None
        else:
            self._graph.marginalize(self._start, t_sw)
        self._fixes = [f for f in self._fixes if f[0] >= t_sw]
        for rows in (self._times, self._x, self._covs, self._odo, self._odo_cov, self._odo_l):
            rows.drop_front(drop)
        self._start = t_sw
        self._belief_memo = None

    # ------------------------------------------------------------------------------------------ queries

    def belief(self, k: int) -> PoseBelief:
        """Gaussian belief of keyframe ``k`` in the window, position covariance in the (east, north) frame.

        Raises:
            ValueError: ``k`` is not in the window.
        """
        i = self._check_in_window(k, "belief")
        memo = self._belief_memo
        if memo is not None and memo[0] == k:
            return memo[1]
        x = self._x.a[i]
        yaw = float(x[2])
        # GTSAM's Pose2 marginal is in the body tangent frame (x = x_hat * Exp(xi)); the position part of xi
        # maps to the world as R(yaw) xi_xy, so Σ_en = R Σ_xy Rᵀ.
        r = rot(yaw)
        cov_en = r @ self._covs.a[i][:2, :2] @ r.T
        cov_en = 0.5 * (cov_en + cov_en.T)
        cov_en.flags.writeable = False
        b = PoseBelief(t_s=float(self._times.a[i]), east_m=float(x[0]), north_m=float(x[1]), yaw_rad=yaw, cov_en_m2=cov_en)
        self._belief_memo = (k, b)
        return b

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
        graph = self._graph if self._graph is not None else self._chain_graph()
        return joint_position_cov(graph.graph, graph.values, keys)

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


load_kernels()
