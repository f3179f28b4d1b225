"""The lawnmowers' planning sigma: the largest cross-track sigma a vehicle can have under the mission's rules.

A worst-case lawnmower is only a worst case if its sigma bounds the uncertainty the vehicle really reaches;
a free constant below that bound is a guess that misses the criterion whenever the vehicle drifts further.
So the sigma is derived from the mission (:func:`lawnmower_sigma`):

* ``zero-error``: 0.
* ``worst-case`` with ``planner.worst_case_sigma_m`` set: that value (an override, for experiments).
* ``worst-case`` with surfacing on demand (``planner.surface_above_sigma_m`` > 0, a vehicle with GPS): the
  surfacing bound. The lawnmower follows the same rule as the adaptive planner (it surfaces before a leg
  whose predicted cross-track sigma would exceed the bound), so no leg is flown with more.
* otherwise: the sigma the noise model predicts along the dead-reckoned survey
  (:func:`dead_reckoned_sigma`): the odometry model of :mod:`vehicle_agent.uncertainty` over the
  lawnmower's own legs and turns from the start prior, with the GPS fixes of scheduled surfacings
  (``planner.surface_every_tracks``). More sigma means closer tracks and a longer survey, which means
  more sigma; the sigma is the least fixed point of that loop, found by iterating from zero. A
  dead-reckoned survey whose sigma outgrows every spacing has none, and is refused (a
  :class:`~fleet.errors.ConfigError` that names the two ways out).

No I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from fleet.config import (
    EstimatorConfig,
    NoiseConfig,
    PlannerConfig,
    VehicleConfig,
)
from fleet.errors import ConfigError
from vehicle_agent.track_frame import TrackFrame
from vehicle_agent.uncertainty import propagate_pose_cov, turn_pose_cov

__all__ = ["SigmaBound", "SigmaSource", "dead_reckoned_sigma", "lawnmower_sigma", "nominal_cells"]

FloatArray = npt.NDArray[np.float64]
SigmaSource = Literal["zero error", "override", "surfacing bound", "dead reckoning"]

_MAX_ITERATIONS: Final = 40
_TOL_M: Final = 0.01  # the fixed point is reached when an iteration adds less than this
_SIGMA_LIMIT_M: Final = 50.0  # a dead-reckoned sigma beyond this has no useful lawnmower


@dataclass(frozen=True, slots=True)
class SigmaBound:
    """A lawnmower's planning sigma and where it comes from (``result.json`` records both).

    Attributes:
        sigma_m: the cross-track sigma every pass is planned with (m).
        source: ``zero error``, ``override`` (``planner.worst_case_sigma_m``), ``surfacing bound``
            (``planner.surface_above_sigma_m``) or ``dead reckoning`` (predicted along the survey).
    """

    sigma_m: float
    source: SigmaSource


def nominal_cells(frame: TrackFrame, cell_m: float) -> FloatArray:
    """(m,) cross-track offsets of the cell centres across the workspace (a lawnmower's 1-D profile)."""
    m = max(1, math.ceil((frame.v_max - frame.v_min) / cell_m - 1e-9))
    out: FloatArray = frame.v_min + (np.arange(m, dtype=np.float64) + 0.5) * cell_m
    return out


def lawnmower_sigma(
    kind: Literal["zero-error", "worst-case"],
    *,
    offsets_for: Callable[[float], list[float]],
    sigma_limit_m: float,
    frame: TrackFrame,
    planner_cfg: PlannerConfig,
    vehicle_cfg: VehicleConfig,
    noise_cfg: NoiseConfig,
    estimator_cfg: EstimatorConfig,
) -> SigmaBound:
    """The planning sigma of a lawnmower (see the module docstring).

    Args:
        kind: which lawnmower.
        offsets_for: the lawnmower's track offsets for a planning sigma (the mode's spacing rule).
        sigma_limit_m: the largest sigma the rule can plan with soundly (strict mode: the sigma at which one
            pass no longer brings any cell to P2, so that only many weak passes combined could; their errors
            are correlated along a dead-reckoned survey, which that combination does not know).
        frame, planner_cfg, vehicle_cfg, noise_cfg, estimator_cfg: the mission.
    """
    if kind == "zero-error":
        return SigmaBound(0.0, "zero error")
    if planner_cfg.worst_case_sigma_m is not None:
        return SigmaBound(float(planner_cfg.worst_case_sigma_m), "override")
    if planner_cfg.surface_above_sigma_m > 0.0 and vehicle_cfg.gps:
        return SigmaBound(float(planner_cfg.surface_above_sigma_m), "surfacing bound")
    sigma = 0.0
    for _ in range(_MAX_ITERATIONS):
        offsets = offsets_for(sigma)
        reached = dead_reckoned_sigma(
            offsets,
            frame=frame,
            planner_cfg=planner_cfg,
            vehicle_cfg=vehicle_cfg,
            noise_cfg=noise_cfg,
            estimator_cfg=estimator_cfg,
        )
        if reached > min(sigma_limit_m, _SIGMA_LIMIT_M) or not math.isfinite(reached):
            sigma = reached
            break
        if reached <= sigma + _TOL_M:
            return SigmaBound(sigma, "dead reckoning")
        sigma = reached
    raise ConfigError(
        "planner.worst_case_sigma_m cannot be derived: without fixes the dead-reckoned cross-track sigma "
        f"of {vehicle_cfg.workspace!r} outgrows every lawnmower spacing (it passes {sigma:.0f} m); "
        "set planner.surface_above_sigma_m (surfacing on demand) or planner.surface_every_tracks, "
        "or give planner.worst_case_sigma_m explicitly"
    )


def dead_reckoned_sigma(
    offsets_m: list[float],
    *,
    frame: TrackFrame,
    planner_cfg: PlannerConfig,
    vehicle_cfg: VehicleConfig,
    noise_cfg: NoiseConfig,
    estimator_cfg: EstimatorConfig,
) -> float:
    """The largest cross-track sigma the odometry model predicts on the legs of a lawnmower (m).

    The vehicle starts at its start pose with the estimator's prior, transits to the first leg, flies the
    legs at ``offsets_m`` (straight, turn margins at both ends, alternating direction) and turns between
    them over a half circle of the spacing; a scheduled surfacing before a leg applies its GPS fixes as one
    Kalman update of the position (which also bounds the heading through the cross-covariance the legs built).
    """
    if not offsets_m:
        return 0.0
    ks = estimator_cfg.keyframe_s
    speed = vehicle_cfg.speed_mps
    cov = np.diag(
        [
            estimator_cfg.prior_sigma_m**2,
            estimator_cfg.prior_sigma_m**2,
            math.radians(estimator_cfg.prior_sigma_deg) ** 2,
        ]
    )
    margin = planner_cfg.turn_margin_m
    here = (vehicle_cfg.start_east_m, vehicle_cfg.start_north_m)
    n_fixes = max(1.0, math.floor(planner_cfg.surface_duration_s / planner_cfg.gps_fix_interval_s))
    fix_var = noise_cfg.gps_sigma_m**2 / n_fixes
    worst = 0.0
    prev_v = frame.v_min
    for i, v in enumerate(offsets_m):
        u_lo, u_hi = frame.u_extent(prev_v, v)
        direction = frame.first_direction * (1 if i % 2 == 0 else -1)
        u0, u1 = (u_lo - margin, u_hi + margin) if direction > 0 else (u_hi + margin, u_lo - margin)
        start = frame.to_en(u0, v)
        end = frame.to_en(u1, v)
        cov = turn_pose_cov(cov, here, start, speed, noise_cfg, ks)  # the turn, or the transit to the first leg
        if vehicle_cfg.gps and i > 0 and planner_cfg.surface_every_tracks > 0 and i % planner_cfg.surface_every_tracks == 0:
            cov = _position_fix(cov, fix_var)
        length = math.hypot(end[0] - start[0], end[1] - start[1])
        yaw = math.atan2(end[1] - start[1], end[0] - start[0])
        n_vec = np.array([-math.sin(yaw), math.cos(yaw)])
        k = max(1, math.ceil(length / (speed * ks)))
        d_e, d_n = (end[0] - start[0]) / k, (end[1] - start[1]) / k
        for _ in range(k):
            cov = propagate_pose_cov(cov, d_e, d_n, length / speed / k, noise_cfg, ks)
            worst = max(worst, float(n_vec @ cov[:2, :2] @ n_vec))
        here = end
        prev_v = v
    return math.sqrt(worst)



def _position_fix(cov: FloatArray, var_m2: float) -> FloatArray:
    """(3, 3) covariance after a position fix of variance ``var_m2`` per axis (a Kalman update)."""
    h = np.zeros((2, 3))
    h[0, 0] = h[1, 1] = 1.0
    s = h @ cov @ h.T + np.eye(2) * var_m2
    gain = cov @ h.T @ np.linalg.inv(s)
    out: FloatArray = cov - gain @ h @ cov
    return 0.5 * (out + out.T)
