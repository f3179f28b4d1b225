"""Ground truth and simulated sensors of one vehicle: unicycle dynamics, ocean current, DVL, AHRS, GPS.

Frames: the local frame is 2-D with x east and y north (metres); ``yaw_rad`` is counter-clockwise from
east (GTSAM Pose2 theta); a compass heading is clockwise from north; the body frame is x forward, y left.

The sensor models match the estimator's odometry noise model *exactly*, so that the estimator can be
tested for consistency against this simulator:

* **DVL.** One reading per :meth:`VehicleSimulator.step` interval: the true mean velocity over ground
  over the interval, ``R(yaw_start)^T (p_end - p_start) / dt``, in the body frame of the vehicle at the
  *start* of the interval, plus white noise N(0, ``noise.dvl_sigma_mps``^2) per body axis, drawn fresh
  for every interval. Hence ``dvl_body_mps * dt_s`` is the true Pose2 between-translation plus noise of
  covariance ``diag((dvl_sigma_mps dt)^2, (dvl_sigma_mps dt)^2)``.
* **Compass.** A gyro-stabilised AHRS whose heading error drifts slowly: the reading is the true heading
  plus ``e(t)``, a random walk ``e(t + dt) = e(t) + N(0, q dt)`` with ``q`` the square of
  ``noise.heading_rw_sigma_deg_per_sqrt_s`` in rad. The estimator uses only the *increments* of
  consecutive readings, whose error then has variance exactly ``q dt``. No white compass jitter is added
  on top (``noise.compass_sigma_deg`` is not used here): it would make consecutive increments correlated
  and the estimator's diagonal odometry model inexact. ``e(t0) = 0`` by default; with
  ``start_compass_sigma_deg`` it is drawn from N(0, that²) instead.

Initial state. By default the vehicle starts exactly at the configured pose with no compass error, which
the estimator, starting from a prior of ``estimator.prior_sigma_m`` and ``prior_sigma_deg`` around that
pose and the first compass reading, over-bounds: its errors on the first leg are far smaller than its
covariance says (mean NEES about 0.65 where a consistent estimator has 3). With ``start_position_sigma_m``
and ``start_compass_sigma_deg`` set to the estimator's prior, the true start position is the configured one
plus N(0, σ²) per axis and the first compass reading is off the true heading by N(0, σ²): the truth is then
a draw from the prior the estimator assumes, and the estimator is consistent from t0. These draws come from
a generator spawned from ``rng`` (it consumes nothing of ``rng``'s own stream), so every other reading is
the same as without them.
* **GPS.** Only when the vehicle is at the surface (depth < 0.2 m) at the end of an interval, at most one
  fix per ``gps_fix_interval_s``; the true position plus N(0, ``noise.gps_sigma_m``^2) per axis.
* **Depth.** True depth plus N(0, ``noise.depth_sigma_m``^2).

Dynamics: a unicycle whose yaw follows a proportional heading controller saturated at
``vehicle.max_turn_rate_dps``; speed through the water follows the command with a first-order lag
(time constant 3 s); velocity over ground is water velocity plus current. The current is a Gauss–Markov
process per axis around ``(current.mean_east_mps, current.mean_north_mps)`` with stationary standard
deviation ``current.sigma_mps`` and correlation time ``current.tau_s``, discretised exactly and started
from its stationary distribution. Depth changes at 0.5 m/s towards 0 (surface) or ``vehicle.depth_m``.

All randomness comes from the :class:`numpy.random.Generator` passed in, in a fixed order, so a run is
reproducible from its seed. Fault injection (:meth:`VehicleSimulator.inject_nonfinite`) only overwrites
readings: the truth and the random stream are the same as without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from fleet.config import Config, CurrentConfig, NoiseConfig, VehicleConfig
from vehicle_agent.beliefs import PositionFix, SensorFrame, heading_from_yaw, wrap_angle, yaw_from_heading

__all__ = [
    "AT_SURFACE_DEPTH_M",
    "FaultKind",
    "HelmCommand",
    "TruthState",
    "VehicleSimulator",
]

FaultKind = Literal["dvl", "compass", "gps", "depth"]

AT_SURFACE_DEPTH_M: Final = 0.2
"""A vehicle shallower than this (m) is at the surface and can get a GPS fix."""

_SPEED_TAU_S: Final = 3.0  # time constant of the speed-through-water lag
_HEADING_GAIN_PER_S: Final = 0.5  # proportional heading controller, before the turn-rate saturation
_DEPTH_RATE_MPS: Final = 0.5  # ascent and descent rate
_TIME_EPS_S: Final = 1e-9  # tolerance when comparing accumulated times
_FAULT_KINDS: Final = ("dvl", "compass", "gps", "depth")


@dataclass(frozen=True, slots=True)
class HelmCommand:
    """What the vehicle's guidance asks of its autopilot.

    Attributes:
        yaw_rad: desired yaw, counter-clockwise from east.
        speed_mps: desired speed through the water (m/s, >= 0).
        surface: True to ascend to (or stay at) the surface; False to dive to the vehicle's ``depth_m``.
    """

    yaw_rad: float
    speed_mps: float
    surface: bool


@dataclass(frozen=True, slots=True)
class TruthState:
    """The true state of the vehicle at one time.

    Attributes:
        t_s: time (s).
        east_m, north_m: position, local frame.
        yaw_rad: yaw, counter-clockwise from east, in [-pi, pi).
        depth_m: depth below the surface (m, >= 0).
        speed_mps: speed through the water (m/s).
        current_east_mps, current_north_mps: ocean current at the vehicle, local frame (m/s).
        at_surface: whether ``depth_m < AT_SURFACE_DEPTH_M``.
    """

    t_s: float
    east_m: float
    north_m: float
    yaw_rad: float
    depth_m: float
    speed_mps: float
    current_east_mps: float
    current_north_mps: float
    at_surface: bool


class VehicleSimulator:
    """Truth and sensor readings of one simulated vehicle; pure and deterministic given its Generator.

    Not thread-safe: owned by the one thread that steps it.

    Args:
        vehicle: start pose, nominal speed, turn-rate limit and survey depth.
        noise: sensor noise (also the estimator's noise model).
        current: the ocean current process.
        gps_fix_interval_s: minimum time between GPS fixes (s, > 0).
        rng: the only source of randomness.
        t0_s: time of the initial state (s).
        internal_dt_s: largest integration step inside :meth:`step` (s, > 0).
        start_depth_m: initial depth (m); the vehicle starts at the surface by default.
        start_speed_mps: initial speed through the water (m/s); at rest by default.
        start_position_sigma_m: standard deviation per axis of the true start position around the
            configured one (m, >= 0; 0: exactly there). Pass the estimator's ``prior_sigma_m``.
        start_compass_sigma_deg: standard deviation of the compass error at t0 (deg, >= 0; 0: none).
            Pass the estimator's ``prior_sigma_deg``.
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        noise: NoiseConfig,
        current: CurrentConfig,
        gps_fix_interval_s: float,
        rng: np.random.Generator,
        *,
        t0_s: float = 0.0,
        internal_dt_s: float = 0.1,
        start_depth_m: float = 0.0,
        start_speed_mps: float = 0.0,
        start_position_sigma_m: float = 0.0,
        start_compass_sigma_deg: float = 0.0,
    ) -> None:
        for name, value in (("gps_fix_interval_s", gps_fix_interval_s), ("internal_dt_s", internal_dt_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name, value in (
            ("start_depth_m", start_depth_m),
            ("start_speed_mps", start_speed_mps),
            ("start_position_sigma_m", start_position_sigma_m),
            ("start_compass_sigma_deg", start_compass_sigma_deg),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not math.isfinite(t0_s):
            raise ValueError(f"t0_s must be finite, got {t0_s!r}")
        self._vehicle = vehicle
        self._noise = noise
        self._current_cfg = current
        self._gps_interval_s = float(gps_fix_interval_s)
        self._rng = rng
        self._internal_dt_s = float(internal_dt_s)
        self._max_rate_rps = math.radians(vehicle.max_turn_rate_dps)
        self._heading_rw_sigma = math.radians(noise.heading_rw_sigma_deg_per_sqrt_s)

        self._t = float(t0_s)
        self._east = vehicle.start_east_m
        self._north = vehicle.start_north_m
        self._yaw = yaw_from_heading(math.radians(vehicle.start_heading_deg))
        self._depth = float(start_depth_m)
        self._speed = float(start_speed_mps)
        c0 = rng.standard_normal(2) * current.sigma_mps
        self._cur_e = current.mean_east_mps + float(c0[0])
        self._cur_n = current.mean_north_mps + float(c0[1])
        self._compass_err_rad = 0.0
        if start_position_sigma_m > 0.0 or start_compass_sigma_deg > 0.0:
            # A spawned generator: the truth's start is drawn without shifting the stream of every later reading.
            w0 = rng.spawn(1)[0].standard_normal(3)
            self._east += start_position_sigma_m * float(w0[0])
            self._north += start_position_sigma_m * float(w0[1])
            self._compass_err_rad = math.radians(start_compass_sigma_deg) * float(w0[2])
        self._start_en = (self._east, self._north)
        self._last_fix_t: float | None = None
        self._faults: dict[str, int] = dict.fromkeys(_FAULT_KINDS, 0)
        self._track: list[tuple[float, float, float, float]] = []

    @classmethod
    def from_config(cls, cfg: Config, vehicle: VehicleConfig, rng: np.random.Generator) -> VehicleSimulator:
        """The mission's simulated vehicle, its true start drawn from the estimator's prior (consistent from t0)."""
        return cls(
            vehicle, cfg.noise, cfg.current, cfg.planner.gps_fix_interval_s, rng,
            start_position_sigma_m=cfg.estimator.prior_sigma_m, start_compass_sigma_deg=cfg.estimator.prior_sigma_deg,
        )

    # ------------------------------------------------------------------------------------------ state

    @property
    def truth(self) -> TruthState:
        """The true state now."""
        return TruthState(
            t_s=self._t,
            east_m=self._east,
            north_m=self._north,
            yaw_rad=self._yaw,
            depth_m=self._depth,
            speed_mps=self._speed,
            current_east_mps=self._cur_e,
            current_north_mps=self._cur_n,
            at_surface=self._depth < AT_SURFACE_DEPTH_M,
        )

    @property
    def start_en_m(self) -> tuple[float, float]:
        """The true start position (east, north), m: the configured one plus any drawn start error."""
        return self._start_en

    @property
    def truth_track(self) -> list[tuple[float, float, float, float]]:
        """``(t_s, east_m, north_m, yaw_rad)`` at the end of every :meth:`step` call, oldest first.

        The initial state is not included (read :attr:`truth` before the first step). The list is the
        simulator's own: do not modify it.
        """
        return self._track

    @property
    def compass_heading_rad(self) -> float:
        """The compass reading now (rad, clockwise from north, in [0, 2 pi)), without drawing any noise.

        Gives the estimator the heading at the start of the first interval; readings at later times come
        with each :class:`SensorFrame`.
        """
        return (heading_from_yaw(self._yaw) + self._compass_err_rad) % (2.0 * math.pi)

    # ------------------------------------------------------------------------------------------ faults

    def inject_nonfinite(self, kind: FaultKind, count: int) -> None:
        """Make the next ``count`` frames carry NaN in one reading, to exercise rejection paths.

        ``'dvl'`` sets both DVL components to NaN; ``'compass'`` the heading; ``'depth'`` the depth;
        ``'gps'`` puts a fix with NaN east and north in every one of those frames, surfaced or not. The
        truth, the other readings and the random stream are unchanged. Calls add up.

        Args:
            kind: which reading.
            count: how many frames (>= 0).
        """
        if kind not in _FAULT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(_FAULT_KINDS)}, got {kind!r}")
        if count < 0:
            raise ValueError(f"count must be >= 0, got {count!r}")
        self._faults[kind] += int(count)

    # ------------------------------------------------------------------------------------------ stepping

    def step(self, dt_s: float, cmd: HelmCommand) -> SensorFrame:
        """Integrate the truth over ``dt_s`` under ``cmd``, then read the sensors for that interval.

        Args:
            dt_s: interval length (s, > 0); split into equal internal steps no longer than
                ``internal_dt_s``.
            cmd: guidance held constant over the interval.

        Returns:
            The readings for the interval that ends at the new time.
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        if not (math.isfinite(cmd.yaw_rad) and math.isfinite(cmd.speed_mps)):
            raise ValueError(f"guidance command must be finite, got {cmd!r}")

        east0, north0, yaw0 = self._east, self._north, self._yaw
        self._integrate(dt_s, cmd)
        self._t += dt_s
        self._track.append((self._t, self._east, self._north, self._yaw))

        # Random draws in a fixed order: DVL (2), compass random walk (1), depth (1), GPS (2 when due).
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        de, dn = self._east - east0, self._north - north0
        # R(yaw0)^T (p_end - p_start) / dt: world (east, north) to the body frame at the interval start.
        v_fwd = (c0 * de + s0 * dn) / dt_s
        v_left = (-s0 * de + c0 * dn) / dt_s
        w_dvl = self._rng.standard_normal(2) * self._noise.dvl_sigma_mps
        dvl = (v_fwd + float(w_dvl[0]), v_left + float(w_dvl[1]))

        self._compass_err_rad += self._heading_rw_sigma * math.sqrt(dt_s) * float(self._rng.standard_normal())
        compass = self.compass_heading_rad
        depth = self._depth + self._noise.depth_sigma_m * float(self._rng.standard_normal())

        gps: PositionFix | None = None
        due = self._last_fix_t is None or self._t - self._last_fix_t >= self._gps_interval_s - _TIME_EPS_S
        if self._depth < AT_SURFACE_DEPTH_M and due:
            w_gps = self._rng.standard_normal(2) * self._noise.gps_sigma_m
            gps = PositionFix(
                t_s=self._t,
                east_m=self._east + float(w_gps[0]),
                north_m=self._north + float(w_gps[1]),
                sigma_m=self._noise.gps_sigma_m,
            )
            self._last_fix_t = self._t

        if self._take_fault("dvl"):
            dvl = (math.nan, math.nan)
        if self._take_fault("compass"):
            compass = math.nan
        if self._take_fault("depth"):
            depth = math.nan
        if self._take_fault("gps"):
            gps = PositionFix(t_s=self._t, east_m=math.nan, north_m=math.nan, sigma_m=self._noise.gps_sigma_m)

        return SensorFrame(
            t_s=self._t, dt_s=dt_s, dvl_body_mps=dvl, compass_heading_rad=compass, depth_m=depth, gps=gps
        )

    def _take_fault(self, kind: str) -> bool:
        if self._faults[kind] > 0:
            self._faults[kind] -= 1
            return True
        return False

    def _integrate(self, dt_s: float, cmd: HelmCommand) -> None:
        """Advance the truth by ``dt_s`` in equal internal steps (time itself is advanced by the caller)."""
        n = max(1, math.ceil(dt_s / self._internal_dt_s - 1e-9))
        h = dt_s / n
        target_speed = max(0.0, cmd.speed_mps)
        speed_cap = max(1.5 * self._vehicle.speed_mps, target_speed)
        target_depth = 0.0 if cmd.surface else self._vehicle.depth_m
        max_dyaw = self._max_rate_rps * h
        # Exact first-order responses over one internal step, so that any internal_dt_s is stable.
        speed_blend = -math.expm1(-h / _SPEED_TAU_S)
        heading_blend = -math.expm1(-_HEADING_GAIN_PER_S * h)
        cur = self._current_cfg
        phi = math.exp(-h / cur.tau_s)
        cur_sd = cur.sigma_mps * math.sqrt(max(0.0, 1.0 - phi * phi))
        w_cur = self._rng.standard_normal((n, 2))  # one draw for the whole interval: fewer calls, same law

        east, north, yaw, speed = self._east, self._north, self._yaw, self._speed
        cur_e, cur_n, depth = self._cur_e, self._cur_n, self._depth
        for k in range(n):
            dyaw = wrap_angle(cmd.yaw_rad - yaw) * heading_blend
            dyaw = min(max(dyaw, -max_dyaw), max_dyaw)
            new_speed = min(speed + (target_speed - speed) * speed_blend, speed_cap)
            yaw_mid = yaw + 0.5 * dyaw
            speed_mid = 0.5 * (speed + new_speed)
            east += h * (speed_mid * math.cos(yaw_mid) + cur_e)
            north += h * (speed_mid * math.sin(yaw_mid) + cur_n)
            yaw = wrap_angle(yaw + dyaw)
            speed = new_speed
            cur_e = cur.mean_east_mps + phi * (cur_e - cur.mean_east_mps) + cur_sd * float(w_cur[k, 0])
            cur_n = cur.mean_north_mps + phi * (cur_n - cur.mean_north_mps) + cur_sd * float(w_cur[k, 1])
            step_depth = _DEPTH_RATE_MPS * h
            depth = depth + min(max(target_depth - depth, -step_depth), step_depth)
        self._east, self._north, self._yaw, self._speed = east, north, yaw, speed
        self._cur_e, self._cur_n, self._depth = cur_e, cur_n, depth
