"""Compiled Pose2 algebra and 3x3 block arithmetic for the smoother's solvers (numba).

Conventions are GTSAM's: a pose is (x, y, theta) with theta counter-clockwise; tangent vectors are right
perturbations in the Expmap chart (``x = x_hat * Exp(xi)``), so Jacobians built from these functions are
the ones GTSAM's Pose2 factors linearise with. Every function takes and returns plain floats or writes into
caller-owned arrays, so the solvers allocate nothing per pose.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = [
    "acc_tn",
    "between",
    "compose",
    "inv3",
    "log_derivative",
    "mm",
    "mv",
    "se2_exp",
    "se2_log",
    "wrap",
]

F64Array = npt.NDArray[np.float64]


@njit(cache=True, nogil=True)
def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def se2_log(x: float, y: float, th: float) -> tuple[float, float, float]:
    """Pose2::Logmap."""
    if abs(th) < 1e-10:
        return x, y, th
    c1 = math.cos(th) - 1.0
    s = math.sin(th)
    det = c1 * c1 + s * s
    return (s * x - c1 * y) * th / det, (c1 * x + s * y) * th / det, th


@njit(cache=True, nogil=True)
def se2_exp(v1: float, v2: float, w: float) -> tuple[float, float, float]:
    """Pose2::Expmap."""
    if abs(w) < 1e-10:
        return v1, v2, w
    s, c = math.sin(w), math.cos(w)
    return (s * v1 - (1.0 - c) * v2) / w, ((1.0 - c) * v1 + s * v2) / w, w


@njit(cache=True, nogil=True)
def between(ax: float, ay: float, at: float, bx: float, by: float, bt: float) -> tuple[float, float, float]:
    """a⁻¹ b."""
    c, s = math.cos(at), math.sin(at)
    dx, dy = bx - ax, by - ay
    return c * dx + s * dy, -s * dx + c * dy, wrap(bt - at)


@njit(cache=True, nogil=True)
def compose(ax: float, ay: float, at: float, bx: float, by: float, bt: float) -> tuple[float, float, float]:
    """a ∘ b."""
    c, s = math.cos(at), math.sin(at)
    return ax + c * bx - s * by, ay + s * bx + c * by, wrap(at + bt)


@njit(cache=True, nogil=True)
def log_derivative(v1: float, v2: float, w: float, out: F64Array) -> None:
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
def inv3(a: F64Array, out: F64Array) -> None:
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
def acc_tn(a: F64Array, b: F64Array, out: F64Array) -> None:
    """out += aᵀ b (3x3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] += a[0, i] * b[0, j] + a[1, i] * b[1, j] + a[2, i] * b[2, j]


@njit(cache=True, nogil=True, inline="always")
def mm(a: F64Array, b: F64Array, out: F64Array) -> None:
    """out = a b (3x3; out distinct from a and b)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True, nogil=True, inline="always")
def mv(a: F64Array, v: F64Array, out: F64Array) -> None:
    """out = a v (3x3 by 3; out distinct from v)."""
    for i in range(3):
        out[i] = a[i, 0] * v[0] + a[i, 1] * v[1] + a[i, 2] * v[2]
