"""Dead-reckoning odometry from DVL and compass readings, with rejection of bad readings.

One keyframe interval's odometry is (dx, dy) = DVL body velocity × dt and dθ = the change of yaw between
consecutive compass readings, with covariance diag((σ_v dt)², (σ_v dt)², q dt) (see :mod:`simulation.vehicle`
for why the heading error is a random walk). A NaN or infinite reading is rejected and counted: a missing
DVL reading is replaced by the last good velocity with a large standard deviation (``fallback_dvl_sigma_mps``),
a missing compass reading by no turn with the heading variance of a full turn-rate limit over the interval,
so the trajectory stays connected and its uncertainty honest.

Every variance comes from the interval's real length ``dt_s``, never from the nominal keyframe interval:
a keyframe that spans a lost link (tens of seconds) gets that many seconds' worth of DVL and heading
variance. The part of it with no DVL data at all (``dvl_gap_s``, from
:class:`~vehicle_agent.drivers.mavlink.keyframes.Keyframe`) is unmeasured motion: it gets the fallback standard
deviation, as a missing reading does.
"""

from __future__ import annotations

import math

import numpy as np

from fleet.config import NoiseConfig
from fleet.errors import NonFiniteReading
from fleet.rejections import RejectionCounter
from vehicle_agent.beliefs import Odometry, PositionFix, wrap_angle, yaw_from_heading

__all__ = ["OdometryBuilder"]


class OdometryBuilder:
    """Turns per-interval DVL and compass readings into :class:`Odometry` for the smoother.

    Owned by the vehicle's estimator thread.
    """

    def __init__(
        self,
        noise: NoiseConfig,
        *,
        initial_heading_rad: float,
        max_turn_rate_dps: float = 10.0,
        fallback_dvl_sigma_mps: float = 0.5,
        rejections: RejectionCounter | None = None,
    ) -> None:
        if not math.isfinite(initial_heading_rad):
            raise NonFiniteReading("initial compass heading is not finite")
        self.noise = noise
        self._yaw = yaw_from_heading(initial_heading_rad)
        self._last_vel = (0.0, 0.0)
        self._q_heading = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s) ** 2
        self._max_turn = math.radians(max_turn_rate_dps)
        self._fallback = fallback_dvl_sigma_mps
        self.rejections = rejections or RejectionCounter("odometry")

    @property
    def yaw_rad(self) -> float:
        """Yaw of the latest accepted compass reading."""
        return self._yaw

    def build(self, t_s: float, dt_s: float, dvl_body_mps: tuple[float, float], compass_heading_rad: float,
              *, dvl_gap_s: float = 0.0) -> Odometry:
        """Odometry over one interval of ``dt_s`` seconds ending at ``t_s``.

        Args:
            dvl_gap_s: the part of the interval with no DVL data (s, clipped to [0, dt_s]); its motion is
                unmeasured and gets ``fallback_dvl_sigma_mps``.
        """
        sv = self.noise.dvl_sigma_mps
        vx, vy = dvl_body_mps
        if math.isfinite(vx) and math.isfinite(vy) and abs(vx) < 20 and abs(vy) < 20:
            self._last_vel = (vx, vy)
        else:
            self.rejections.reject("dvl_nonfinite", f"DVL reading {dvl_body_mps!r} at t={t_s:.1f}s",
                                   error=NonFiniteReading(f"DVL reading {dvl_body_mps!r} is not finite"))
            vx, vy = self._last_vel
            sv = max(sv, self._fallback)
        var_th = self._q_heading * dt_s
        if math.isfinite(compass_heading_rad):
            yaw = yaw_from_heading(compass_heading_rad)
            dth = wrap_angle(yaw - self._yaw)
            self._yaw = yaw
        else:
            self.rejections.reject("compass_nonfinite", f"compass reading {compass_heading_rad!r} at t={t_s:.1f}s",
                                   error=NonFiniteReading(f"compass reading {compass_heading_rad!r} is not finite"))
            dth = 0.0
            var_th = (self._max_turn * dt_s) ** 2 + var_th
        gap = min(max(dvl_gap_s, 0.0), dt_s) if math.isfinite(dvl_gap_s) else dt_s
        # Velocity error held over the measured part, unknown motion over the gap: their displacements add.
        var_xy = (sv * (dt_s - gap)) ** 2 + (max(sv, self._fallback) * gap) ** 2
        cov = np.diag([var_xy, var_xy, var_th])
        return Odometry(t_s, vx * dt_s, vy * dt_s, dth, cov)

    def accept_fix(self, fix: PositionFix | None) -> PositionFix | None:
        """The fix if it is usable, else None (a bad one is counted)."""
        if fix is None:
            return None
        if not (math.isfinite(fix.east_m) and math.isfinite(fix.north_m) and math.isfinite(fix.sigma_m)) or fix.sigma_m <= 0:
            self.rejections.reject("gps_nonfinite", f"GPS fix {fix!r}", error=NonFiniteReading(f"GPS fix {fix!r} is not finite"))
            return None
        return fix
