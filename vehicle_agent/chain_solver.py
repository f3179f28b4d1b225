"""The smoother's window as a chain, solved by compiled Gauss-Newton (numba).

The window as a chain: poses 0..m-1 (window order), a prior on pose 0 (R Log(anchor⁻¹ x) - b, GTSAM's
LinearContainerFactor or PriorFactorPose2), an odometry factor between each pose and the previous one
(BetweenFactorPose2: Log(z⁻¹ x_{i-1}⁻¹ x_i) whitened by L, Lᵀ L = Q⁻¹), and position fixes
(PoseTranslationPrior2D: (t_i - z) / sigma). Tangent vectors are GTSAM's: right perturbations in the
Expmap chart, so the Gauss-Newton solution and the marginals are those GTSAM computes on the same graph.
The normal equations are block tridiagonal (3x3 blocks): one forward elimination and one back
substitution per iteration, and the marginals of every pose from the same elimination
(``tests/unit/vehicle_agent/test_smoother.py`` checks them against GTSAM).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from vehicle_agent.pose2_kernels import (
    acc_tn,
    between,
    compose,
    inv3,
    log_derivative,
    mm,
    mv,
    se2_exp,
    se2_log,
)

__all__ = ["chain_marginal_prior", "chain_solve", "load_kernels"]

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]


@njit(cache=True, nogil=True)
def _prior_terms(
    x: F64Array, anchor: F64Array, prior_r: F64Array, prior_b: F64Array, prior_linear: bool,
    d: F64Array, g: F64Array, build: bool, cost: float,
) -> float:
    """The prior on pose 0: its cost added to ``cost``; with ``build``, its normal equations into d[0], g[0]."""
    jr = np.zeros((3, 3))
    h1 = np.zeros((3, 3))
    e = np.zeros(3)
    p = between(anchor[0], anchor[1], anchor[2], x[0, 0], x[0, 1], x[0, 2])
    v = se2_log(p[0], p[1], p[2])
    log_derivative(v[0], v[1], v[2], jr)
    for r in range(3):
        e[r] = prior_r[r, 0] * v[0] + prior_r[r, 1] * v[1] + prior_r[r, 2] * v[2] - prior_b[r]
        cost += 0.5 * e[r] * e[r]
    if build:
        if prior_linear:
            h1[:] = prior_r
        else:
            mm(prior_r, jr, h1)
        acc_tn(h1, h1, d[0])
        for r in range(3):
            g[0, r] += h1[0, r] * e[0] + h1[1, r] * e[1] + h1[2, r] * e[2]
    return cost


@njit(cache=True, nogil=True)
def _odometry_terms(
    x: F64Array, m: int, odo: F64Array, odo_l: F64Array, d: F64Array, b: F64Array, g: F64Array, build: bool,
    cost: float,
) -> float:
    """The odometry factors (i - 1, i), i = 1..m-1: cost added to ``cost``; with ``build``, their blocks."""
    jr = np.zeros((3, 3))
    h1 = np.zeros((3, 3))
    h2 = np.zeros((3, 3))
    ad = np.zeros((3, 3))
    ad[2, 2] = 1.0
    e = np.zeros(3)
    for i in range(1, m):
        hx = between(x[i - 1, 0], x[i - 1, 1], x[i - 1, 2], x[i, 0], x[i, 1], x[i, 2])
        rz = between(odo[i, 0], odo[i, 1], odo[i, 2], hx[0], hx[1], hx[2])
        v = se2_log(rz[0], rz[1], rz[2])
        li = odo_l[i]
        for r in range(3):
            e[r] = li[r, 0] * v[0] + li[r, 1] * v[1] + li[r, 2] * v[2]
            cost += 0.5 * e[r] * e[r]
        if not build:
            continue
        log_derivative(v[0], v[1], v[2], jr)
        mm(li, jr, h2)
        # Ad(h⁻¹) for h = x_{i-1}⁻¹ x_i: h⁻¹ = (R_hᵀ, -R_hᵀ t_h, -θ_h).
        c, s = math.cos(hx[2]), math.sin(hx[2])
        ix, iy = -(c * hx[0] + s * hx[1]), -(-s * hx[0] + c * hx[1])
        ad[0, 0], ad[0, 1], ad[0, 2] = c, s, iy
        ad[1, 0], ad[1, 1], ad[1, 2] = -s, c, -ix
        mm(h2, ad, h1)
        for r in range(3):
            for q in range(3):
                h1[r, q] = -h1[r, q]
        acc_tn(h1, h1, d[i - 1])
        acc_tn(h2, h2, d[i])
        acc_tn(h1, h2, b[i - 1])
        for r in range(3):
            g[i - 1, r] += h1[0, r] * e[0] + h1[1, r] * e[1] + h1[2, r] * e[2]
            g[i, r] += h2[0, r] * e[0] + h2[1, r] * e[1] + h2[2, r] * e[2]
    return cost


@njit(cache=True, nogil=True)
def _fix_terms(
    x: F64Array, m: int, fix_i: I64Array, fix_z: F64Array, fix_s: F64Array, d: F64Array, g: F64Array,
    build: bool, cost: float,
) -> float:
    """The position fixes on poses 0..m-1: cost added to ``cost``; with ``build``, their blocks."""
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
def _linearize(
    x: F64Array, m: int, odo: F64Array, odo_l: F64Array,
    fix_i: I64Array, fix_z: F64Array, fix_s: F64Array,
    anchor: F64Array, prior_r: F64Array, prior_b: F64Array,
    prior_linear: bool, d: F64Array, b: F64Array, g: F64Array,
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
    cost = _prior_terms(x, anchor, prior_r, prior_b, prior_linear, d, g, build, 0.0)
    cost = _odometry_terms(x, m, odo, odo_l, d, b, g, build, cost)
    return _fix_terms(x, m, fix_i, fix_z, fix_s, d, g, build, cost)


@njit(cache=True, nogil=True)
def _eliminate(d: F64Array, b: F64Array, g: F64Array, m: int, s_inv: F64Array, y: F64Array) -> None:
    """Forward elimination of the block tridiagonal system: s_inv[i] the inverse Schur complement of pose i
    after poses < i, y[i] its reduced gradient."""
    s = np.empty((3, 3))
    lam = np.empty((3, 3))
    tmp = np.empty((3, 3))
    v = np.empty(3)
    inv3(d[0], s_inv[0])
    y[0] = g[0]
    for i in range(1, m):
        lam[:] = 0.0
        acc_tn(b[i - 1], s_inv[i - 1], lam)  # bᵀ S⁻¹ (S⁻¹ symmetric)
        mm(lam, b[i - 1], tmp)
        for r in range(3):
            for q in range(3):
                s[r, q] = d[i, r, q] - tmp[r, q]
        inv3(s, s_inv[i])
        mv(lam, y[i - 1], v)
        for r in range(3):
            y[i, r] = g[i, r] - v[r]


@njit(cache=True, nogil=True)
def _solve_step(
    d: F64Array, b: F64Array, g: F64Array, m: int, s_inv: F64Array, y: F64Array, delta: F64Array
) -> None:
    """delta (m, 3) = -H⁻¹ g."""
    _eliminate(d, b, g, m, s_inv, y)
    v = np.empty(3)
    w = np.empty(3)
    mv(s_inv[m - 1], y[m - 1], v)
    delta[m - 1] = -v
    for i in range(m - 2, -1, -1):
        mv(b[i], delta[i + 1], w)
        for r in range(3):
            w[r] += y[i, r]
        mv(s_inv[i], w, v)
        delta[i] = -v


@njit(cache=True, nogil=True)
def _retract(x: F64Array, delta: F64Array, step: float, m: int, out: F64Array) -> None:
    """out = x ∘ Exp(step delta), pose by pose."""
    for i in range(m):
        v = se2_exp(step * delta[i, 0], step * delta[i, 1], step * delta[i, 2])
        p = compose(x[i, 0], x[i, 1], x[i, 2], v[0], v[1], v[2])
        out[i, 0], out[i, 1], out[i, 2] = p[0], p[1], p[2]


@njit(cache=True, nogil=True)
def _marginals(d: F64Array, b: F64Array, g: F64Array, m: int, covs: F64Array) -> None:
    """Every pose's marginal covariance into covs[:m], from the normal equations at the solution: the
    forward elimination, then the backward pass Σ_i = S_i⁻¹ + G_i Σ_{i+1} G_iᵀ (G_i = S_i⁻¹ b_i)."""
    s_inv = np.empty((m, 3, 3))
    y = np.empty((m, 3))
    _eliminate(d, b, g, m, s_inv, y)
    covs[m - 1] = s_inv[m - 1]
    gain = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(m - 2, -1, -1):
        mm(s_inv[i], b[i], gain)
        mm(gain, covs[i + 1], tmp)
        for r in range(3):
            for q in range(3):
                covs[i, r, q] = s_inv[i, r, q] + tmp[r, 0] * gain[q, 0] + tmp[r, 1] * gain[q, 1] + tmp[r, 2] * gain[q, 2]
        for r in range(3):
            for q in range(r + 1, 3):
                a = 0.5 * (covs[i, r, q] + covs[i, q, r])
                covs[i, r, q] = a
                covs[i, q, r] = a


@njit(cache=True, nogil=True)
def chain_solve(
    x: F64Array, m: int, odo: F64Array, odo_l: F64Array,
    fix_i: I64Array, fix_z: F64Array, fix_s: F64Array,
    anchor: F64Array, prior_r: F64Array, prior_b: F64Array,
    prior_linear: bool, covs: F64Array, max_iterations: int, tol: float,
) -> int:
    """Gauss-Newton (halving a step that raises the cost) on poses x[:m] in place, then every marginal
    covariance into covs[:m] at the solution. Returns the iterations run (-1 if the cost went non-finite)."""
    d = np.empty((m, 3, 3))
    b = np.empty((max(m - 1, 1), 3, 3))
    g = np.empty((m, 3))
    # The normal equations at the trial point, built while its cost is computed: an accepted step (the usual
    # case) swaps them in instead of linearising the same point twice. The cost is the same sum either way.
    d_t = np.empty((m, 3, 3))
    b_t = np.empty((max(m - 1, 1), 3, 3))
    g_t = np.empty((m, 3))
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
            new_cost = _linearize(
                trial, m, odo, odo_l, fix_i, fix_z, fix_s, anchor, prior_r, prior_b, prior_linear, d_t, b_t, g_t, True
            )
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
        cost = new_cost
        d, d_t = d_t, d
        b, b_t = b_t, b
        g, g_t = g_t, g
        if small or converged:
            break
    _marginals(d, b, g, m, covs)
    return it


@njit(cache=True, nogil=True)
def chain_marginal_prior(
    x: F64Array, t: int, odo: F64Array, odo_l: F64Array,
    fix_i: I64Array, fix_z: F64Array, fix_s: F64Array,
    anchor: F64Array, prior_r: F64Array, prior_b: F64Array,
    prior_linear: bool,
) -> tuple[F64Array, F64Array]:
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
    inv3(s_inv[t], lam)
    return 0.5 * (lam + lam.T), y[t].copy()


def load_kernels() -> None:
    """Solve and marginalise a two-pose chain once, so that a process loads the compiled code when it
    imports the smoother rather than at its first global update."""
    odo = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    eye = np.stack([np.eye(3), np.eye(3)])
    x = odo.copy()
    none_i, none_z, none_s = np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros(0)
    chain_solve(x, 2, odo, eye, none_i, none_z, none_s, np.zeros(3), np.eye(3), np.zeros(3), False, np.empty((2, 3, 3)), 5, 1e-9)
    chain_marginal_prior(x, 1, odo, eye, none_i, none_z, none_s, np.zeros(3), np.eye(3), np.zeros(3), False)
