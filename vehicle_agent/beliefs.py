"""Plain values passed between the estimator, the coverage engine and the planner.

Frames: the local frame is 2-D with x east and y north (metres). A pose's ``yaw_rad`` is GTSAM's Pose2
theta: counter-clockwise from east. A compass heading is clockwise from north; convert with
:func:`yaw_from_heading` / :func:`heading_from_yaw`. Odometry is in the body frame of the earlier pose
(x forward, y left), as GTSAM's ``BetweenFactorPose2`` expects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "Odometry",
    "PoseBelief",
    "PositionFix",
    "heading_from_yaw",
    "wrap_angle",
    "yaw_from_heading",
]


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_from_heading(heading_rad: float) -> float:
    """Compass heading (clockwise from north) to yaw (counter-clockwise from east)."""
    return wrap_angle(math.pi / 2.0 - heading_rad)


def heading_from_yaw(yaw_rad: float) -> float:
    """Yaw (counter-clockwise from east) to compass heading (clockwise from north), in [0, 2 pi)."""
    return (math.pi / 2.0 - yaw_rad) % (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class Odometry:
    """Change in pose from one keyframe to the next, in the body frame of the earlier one.

    Attributes:
        t_s: time of the later keyframe (s).
        dx_m, dy_m: translation, body frame (x forward, y left).
        dtheta_rad: change of yaw.
        cov: (3, 3) covariance over (dx, dy, dtheta), GTSAM Pose2 tangent order.
    """

    t_s: float
    dx_m: float
    dy_m: float
    dtheta_rad: float
    cov: npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PositionFix:
    """A GPS position fix in the local frame, isotropic standard deviation ``sigma_m`` per axis."""

    t_s: float
    east_m: float
    north_m: float
    sigma_m: float


@dataclass(frozen=True, slots=True)
class PoseBelief:
    """Gaussian belief of one pose, as the coverage engine consumes it.

    Attributes:
        t_s: time (s).
        east_m, north_m: mean position, local frame.
        yaw_rad: mean yaw, counter-clockwise from east.
        cov_en_m2: (2, 2) position covariance in the local (east, north) frame.
    """

    t_s: float
    east_m: float
    north_m: float
    yaw_rad: float
    cov_en_m2: npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """What the vehicle's sensors report for one keyframe interval.

    Attributes:
        t_s: end of the interval (s).
        dt_s: length of the interval (s).
        dvl_body_mps: mean velocity over ground over the interval, body frame (x forward, y left) of the
            vehicle at the start of the interval, plus noise (m/s).
        compass_heading_rad: compass heading at ``t_s``, clockwise from north, in [0, 2 pi), with its
            random-walk error.
        depth_m: depth at ``t_s`` plus noise (m).
        gps: a position fix at ``t_s`` when at the surface and one is due, else None.
        dvl_gap_s: the part of the interval with no DVL data (a lost link, a late start), s; the odometry
            treats its motion as unmeasured. Always 0 from the simulator.
        recording: whether the side-scan sonar logged usable data over the interval, as the vehicle flew
            it (the simulator knows: it may have flown an older setpoint, or none while its agent was down);
            None when the driver cannot tell, and the agent takes its own guidance's word.
    """

    t_s: float
    dt_s: float
    dvl_body_mps: tuple[float, float]
    compass_heading_rad: float
    depth_m: float
    gps: PositionFix | None
    dvl_gap_s: float = 0.0
    recording: bool | None = None
