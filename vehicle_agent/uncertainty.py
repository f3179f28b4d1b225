"""Predicted pose uncertainty for planning: the odometry model forward, and smoothed once a fix is known.

Covariance prediction (:func:`propagate_pose_cov`) is the Pose2 odometry model in the local frame,
Σ ← A Σ Aᵀ + Q per keyframe, A = [[1, 0, −Δn], [0, 1, Δe], [0, 0, 1]],
Q = diag((σ_dvl dt)², (σ_dvl dt)², q dt) with q the heading random-walk intensity (rad²/s).

No I/O.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from fleet.config import (
    NoiseConfig,
)
from vehicle_agent.beliefs import PoseBelief

__all__ = [
    "cross_track_profile",
    "leg_sigma_max",
    "propagate_pose_cov",
    "smoothed_cross_track_sigma",
    "turn_pose_cov",
    "world_pose_cov",
]

FloatArray = npt.NDArray[np.float64]


# ---------------------------------------------------------------------------------------------- covariance


def world_pose_cov(
    belief: PoseBelief, pose_cov: FloatArray | None, default_heading_sigma_rad: float
) -> FloatArray:
    """(3, 3) pose covariance over (east, north, yaw) in the local frame.

    Args:
        belief: the pose estimate (its ``cov_en_m2`` is used when ``pose_cov`` is None).
        pose_cov: (3, 3) Pose2 covariance in GTSAM's body tangent order (x, y, theta), as
            ``TrajectorySmoother.cov_pose`` returns it; or None.
        default_heading_sigma_rad: heading sigma assumed without ``pose_cov`` (no cross-correlation).
    """
    if pose_cov is None:
        out = np.zeros((3, 3))
        out[:2, :2] = belief.cov_en_m2
        out[2, 2] = default_heading_sigma_rad**2
        return out
    c, s = math.cos(belief.yaw_rad), math.sin(belief.yaw_rad)
    # Body tangent to local frame: the position part rotates by R(yaw), theta is unchanged.
    g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = g @ np.asarray(pose_cov, dtype=np.float64) @ g.T
    return 0.5 * (out + out.T)


def propagate_pose_cov(
    cov_w: FloatArray,
    d_east_m: float,
    d_north_m: float,
    dt_s: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> FloatArray:
    """One odometry step of the (east, north, yaw) covariance: Σ ← A Σ Aᵀ + Q.

    Args:
        cov_w: (3, 3) covariance in the local frame.
        d_east_m, d_north_m: the step's displacement.
        dt_s: the step's duration; Q is that of the keyframe model, scaled to ``dt_s``.
        noise: DVL and heading random-walk noise.
        keyframe_s: the estimator's keyframe interval (the DVL noise is per keyframe).
    """
    a = np.array([[1.0, 0.0, -d_north_m], [0.0, 1.0, d_east_m], [0.0, 0.0, 1.0]])
    q_pos = noise.dvl_sigma_mps**2 * keyframe_s * dt_s  # = (σ_dvl dt)² when dt = keyframe_s
    q_yaw = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2 * dt_s
    out = a @ cov_w @ a.T
    out[0, 0] += q_pos
    out[1, 1] += q_pos
    out[2, 2] += q_yaw
    return out


def turn_pose_cov(
    cov_w: FloatArray,
    from_en: tuple[float, float],
    to_en: tuple[float, float],
    speed_mps: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> FloatArray:
    """The (east, north, yaw) covariance after a turn from ``from_en`` to ``to_en``.

    The turn is taken as roughly a half circle over the chord: pi/2 times as long, the same net
    displacement, propagated one keyframe at a time.
    """
    d_e, d_n = to_en[0] - from_en[0], to_en[1] - from_en[1]
    t_turn = 0.5 * math.pi * math.hypot(d_e, d_n) / speed_mps
    k = max(1, math.ceil(t_turn / keyframe_s))
    cov = cov_w
    for _ in range(k):
        cov = propagate_pose_cov(cov, d_e / k, d_n / k, t_turn / k, noise, keyframe_s)
    return cov


def leg_sigma_max(
    cov_w: FloatArray,
    yaw_rad: float,
    length_m: float,
    speed_mps: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> float:
    """The largest cross-track sigma predicted along a straight leg flown from covariance ``cov_w`` (m)."""
    _, sig = cross_track_profile(cov_w, yaw_rad, length_m, speed_mps, noise, keyframe_s)
    return float(np.max(sig))


def cross_track_profile(
    cov_w: FloatArray,
    yaw_rad: float,
    length_m: float,
    speed_mps: float,
    noise: NoiseConfig,
    keyframe_s: float,
) -> tuple[FloatArray, FloatArray]:
    """Predicted cross-track sigma along a straight line: (s_m, sigma_m), both (k,), s from 0 to length."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    # Only the cross-track row of the covariance matters: y_c = n·p with n = (-sin, cos); in a frame aligned
    # with the line, one step adds d to the cross-track error per radian of heading error.
    n_vec = np.array([-s, c])
    p_cc = float(n_vec @ cov_w[:2, :2] @ n_vec)
    p_ct = float(n_vec @ cov_w[:2, 2])
    p_tt = float(cov_w[2, 2])
    step = speed_mps * keyframe_s
    k = max(1, math.ceil(length_m / step))
    q_pos = (noise.dvl_sigma_mps * keyframe_s) ** 2
    q_yaw = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2 * keyframe_s
    ss = np.empty(k + 1)
    sig = np.empty(k + 1)
    ss[0], sig[0] = 0.0, math.sqrt(max(p_cc, 0.0))
    for i in range(1, k + 1):
        p_cc += 2.0 * step * p_ct + step * step * p_tt + q_pos
        p_ct += step * p_tt
        p_tt += q_yaw
        ss[i] = i * step
        sig[i] = math.sqrt(max(p_cc, 0.0))
    return ss, sig


def smoothed_cross_track_sigma(
    cov_w: FloatArray,
    yaw_rad: float,
    length_m: float,
    speed_mps: float,
    noise: NoiseConfig,
    keyframe_s: float,
    fix_var_m2: float,
    fix_after_m: float,
) -> tuple[FloatArray, FloatArray]:
    """Cross-track sigma along a straight line once a position fix after its end has been smoothed in.

    The forward model is that of :func:`cross_track_profile` (cross-track error and heading error, from
    ``cov_w`` at the start); a fix of variance ``fix_var_m2`` on the cross-track error ``fix_after_m`` past
    the end is applied and a Rauch–Tung–Striebel pass carries it back.

    Returns:
        (s_m, sigma_m), both (k,), s from 0 to ``length_m``.
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    n_vec = np.array([-s, c])
    p = np.array(
        [
            [float(n_vec @ cov_w[:2, :2] @ n_vec), float(n_vec @ cov_w[:2, 2])],
            [float(n_vec @ cov_w[:2, 2]), float(cov_w[2, 2])],
        ]
    )
    step = speed_mps * keyframe_s
    k_leg = max(1, math.ceil(length_m / step))
    k = k_leg + max(0, math.ceil(fix_after_m / step))
    f = np.array([[1.0, step], [0.0, 1.0]])
    q = np.diag([(noise.dvl_sigma_mps * keyframe_s) ** 2, math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2 * keyframe_s])
    filt = np.empty((k + 1, 2, 2))
    pred = np.empty((k + 1, 2, 2))
    filt[0] = pred[0] = p
    for i in range(1, k + 1):
        pred[i] = f @ filt[i - 1] @ f.T + q
        filt[i] = pred[i]
    # The fix on the cross-track error at the last step (a scalar Kalman update).
    h = filt[k]
    gain = h[:, 0] / (h[0, 0] + fix_var_m2)
    filt[k] = h - np.outer(gain, h[0, :])
    sm = filt[k].copy()
    out = np.empty(k + 1)
    out[k] = sm[0, 0]
    for i in range(k - 1, -1, -1):
        cgain = filt[i] @ f.T @ np.linalg.inv(pred[i + 1])
        sm = filt[i] + cgain @ (sm - pred[i + 1]) @ cgain.T
        out[i] = sm[0, 0]
    ss: FloatArray = np.arange(k_leg + 1, dtype=np.float64) * step
    sig: FloatArray = np.sqrt(np.maximum(out[: k_leg + 1], 0.0))
    return ss, sig
