"""Line-of-sight guidance and the survey mission state machine of one vehicle.

Everything runs on the *estimated* pose (the vehicle does not know the truth). Frames: local x east, y north
(m); yaw counter-clockwise from east (rad). Cross-track errors are signed, positive to the left of the leg.

Mission (:class:`SurveyGuidance`)::

    transit ──(past the leg start, on the line)──> leg ──(past the leg end)──> next leg from the planner
       ^                                                   │            │
       │                        (surface before this leg)  v            v (planner done)
       └──────────────(after surface_duration_s)──── surfacing        done

In ``transit`` and ``surfacing`` the vehicle first pursues an approach point on the leg line,
``lookahead_m`` plus two minimum turn radii before the leg start (room to settle before the workspace
edge), then follows the line with integral line-of-sight guidance (Børhaug et al. 2008; it crabs against
a steady cross current instead of keeping a standing offset). It does not leave the approach point while
surfacing, nor while heading against the leg: it circles the point instead, so a leg always starts
submerged and on a clean run-in. The sonar records while on the leg with the estimated yaw within
``heading_tolerance_deg`` of the commanded yaw (not turning; crabbing is fine). Once it records on a leg,
the command stays within that tolerance of the current yaw: a global update that moves the estimate a metre
or two across track (an acoustic range, every TDMA cycle) asks for a line-of-sight correction of 10-15
degrees, and stopping the sonar for that one keyframe left a strip one segment long unrecorded, which the next
leg then had to sag over (its slope is limited to 0.1). The correction is flown out at the tolerance instead,
as a turn no sharper than the ones the sonar already records through.

The planner is asked for feedback every ``update_interval_s``: in ``transit`` (from the end of any
surfacing, whose GPS fixes have by then improved the map, to the leg start) to revise the leg before it
starts, and on the leg for the real-time feedback. Never while surfacing.

Legs may be polylines (the adaptive planner's tracks follow the frontier, slope at most 0.1). Along-track
distance is measured along the leg's chord, the cross-track error from the polyline at that point, and the
line-of-sight yaw adds the direction of the path over the lookahead distance, so the command turns
smoothly through the polyline's vertices and the sonar records on it as on a straight leg.

Not thread-safe; owned by the vehicle's mission thread. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from fleet.config import PlannerConfig, VehicleConfig
from vehicle_agent.beliefs import PoseBelief, wrap_angle
from vehicle_agent.planner import CoverageView, SurveyPlanner
from vehicle_agent.track_frame import Leg

__all__ = ["GuidanceOutput", "Phase", "SurveyGuidance", "los_yaw", "track_errors"]

Phase = Literal["transit", "leg", "surfacing", "done"]
_Stage = Literal["approach", "line"]

_CAPTURE_TURN_RADII: Final = 1.2  # approach point captured within this many minimum turn radii
_CAPTURE_ALIGN_RAD: Final = math.radians(150.0)  # never leave the approach point heading against the leg
_HOLD_FRACTION: Final = 1.0 - 1e-9  # a held correction stays just inside the heading tolerance
_ILOS_KAPPA: Final = 0.2  # integral LOS gain (dimensionless, Borhaug et al. 2008)
_ILOS_MAX_CRAB_RAD: Final = math.radians(30.0)  # anti-windup: the integral term never asks for more crab
_ILOS_ACTIVE_M: Final = 5.0  # integrate only this close to the line (no windup in turn-ins)


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    """What the guidance asks for at one step, and why.

    Attributes:
        t_s: time of the step (s).
        yaw_rad: desired yaw, counter-clockwise from east.
        speed_mps: desired speed through the water (m/s).
        surface: True to ascend to (or stay at) the surface.
        recording: True while the side-scan data are usable (on a leg, heading aligned).
        phase: the mission phase.
        leg_index: index of the leg being approached or followed; -1 when there is none.
        pass_ended: True on the step where ``recording`` turns off (call ``CoverageMap.end_pass``).
        along_track_m: estimated distance along the leg from its start (nan when done).
        cross_track_m: estimated cross-track error, positive left of the leg (nan when done).
    """

    t_s: float
    yaw_rad: float
    speed_mps: float
    surface: bool
    recording: bool
    phase: Phase
    leg_index: int
    pass_ended: bool
    along_track_m: float
    cross_track_m: float


def track_errors(east_m: float, north_m: float, leg: Leg) -> tuple[float, float]:
    """(along-track from the leg start, cross-track positive left) of a position, metres.

    Along-track is measured along the leg's chord; cross-track from the leg's polyline at that along-track
    position (for a straight leg, from the line).
    """
    along, left = _chord_coordinates(east_m, north_m, leg)
    if leg.straight:
        return along, left
    s, lat = leg.lateral_profile()
    return along, left - float(_path_lateral(np.array([along]), s, lat)[0])


def los_yaw(east_m: float, north_m: float, leg: Leg, lookahead_m: float, *, integral_m: float = 0.0) -> float:
    """Line-of-sight yaw: toward the point ``lookahead_m`` ahead of the position's projection on the leg.

    For a polyline leg the path's direction over the lookahead (from the projection to the point
    ``lookahead_m`` further along the chord) is added to the chord's yaw. ``integral_m`` (κ times the
    integral state of integral LOS) is added to the cross-track error, so that a steady cross current is
    crabbed against without a standing offset.
    """
    along, left = _chord_coordinates(east_m, north_m, leg)
    path_rad = 0.0
    cross = left
    if not leg.straight:
        s, lat = leg.lateral_profile()
        here, there = _path_lateral(np.array([along, along + lookahead_m]), s, lat)
        cross = left - float(here)
        path_rad = math.atan2(float(there - here), lookahead_m)
    return wrap_angle(leg.yaw_rad + path_rad + math.atan2(-(cross + integral_m), lookahead_m))


def _clip(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


def _path_lateral(along_m: npt.NDArray[np.float64], s: npt.NDArray[np.float64], lat: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The polyline's lateral offset from the chord at ``along_m``; beyond its ends, along its end segments."""
    out: npt.NDArray[np.float64] = np.interp(along_m, s, lat)
    k0 = (lat[1] - lat[0]) / max(s[1] - s[0], 1e-9)
    k1 = (lat[-1] - lat[-2]) / max(s[-1] - s[-2], 1e-9)
    out = np.where(along_m < s[0], lat[0] + (along_m - s[0]) * k0, out)
    out = np.where(along_m > s[-1], lat[-1] + (along_m - s[-1]) * k1, out)
    return out


def _chord_coordinates(east_m: float, north_m: float, leg: Leg) -> tuple[float, float]:
    """(along the chord from the leg start, left of the chord) of a position, metres."""
    length = leg.length_m
    if length <= 0.0:
        return 0.0, 0.0
    de = (leg.end_east_m - leg.start_east_m) / length
    dn = (leg.end_north_m - leg.start_north_m) / length
    re, rn = east_m - leg.start_east_m, north_m - leg.start_north_m
    return de * re + dn * rn, de * rn - dn * re


class SurveyGuidance:
    """Drives one vehicle through the planner's legs (see the module docstring).

    Args:
        planner: the survey planner; asked for each next leg at the end of the previous one, to revise it
            every ``update_interval_s`` in transit, and for feedback every ``update_interval_s`` on the leg.
        coverage_map: the vehicle's coverage map (read by the planner).
        planner_cfg: lookahead, surfacing schedule and duration.
        vehicle_cfg: survey speed and turn rate.
        update_interval_s: period of the planner's revisions in transit and feedback on a leg (s).
        heading_tolerance_deg: largest yaw error for which the sonar data are recorded.
    """

    def __init__(
        self,
        planner: SurveyPlanner,
        coverage_map: CoverageView,
        *,
        planner_cfg: PlannerConfig,
        vehicle_cfg: VehicleConfig,
        update_interval_s: float = 5.0,
        heading_tolerance_deg: float = 10.0,
    ) -> None:
        self.planner = planner
        self.coverage_map = coverage_map
        self._pc = planner_cfg
        self._speed = vehicle_cfg.speed_mps
        turn_radius_m = vehicle_cfg.speed_mps / math.radians(vehicle_cfg.max_turn_rate_dps)
        self._approach_m = planner_cfg.lookahead_m + 2.0 * turn_radius_m
        self._capture_m = max(0.5 * planner_cfg.lookahead_m, _CAPTURE_TURN_RADII * turn_radius_m)
        self._update_interval_s = update_interval_s
        self._tol_rad = math.radians(heading_tolerance_deg)
        self._phase: Phase = "transit"
        self._stage: _Stage = "approach"
        self._started = False
        self._surface_until_s = -math.inf
        self._last_update_s = -math.inf
        self._recording = False
        self._e_int_m = 0.0  # integral LOS state
        self._t_prev_s: float | None = None
        self.legs_completed = 0

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def leg(self) -> Leg | None:
        """The leg being approached or followed (as the planner last moved it)."""
        return self.planner.current_leg()

    def step(
        self, t_s: float, belief: PoseBelief, *, pose_cov: npt.NDArray[np.float64] | None = None
    ) -> GuidanceOutput:
        """Advance the mission to time ``t_s`` with the current estimate; returns the command.

        Args:
            t_s: time (s), non-decreasing between calls.
            belief: the estimated pose now.
            pose_cov: optional (3, 3) Pose2 covariance (body tangent order) for the planner's prediction.
        """
        if not self._started:
            self._started = True
            if self.planner.next_leg(belief, self.coverage_map, pose_cov=pose_cov) is None:
                self._phase = "done"
        leg = self.planner.current_leg()
        if self._phase == "done" or leg is None:
            self._phase = "done"
            return self._emit(t_s, belief.yaw_rad, 0.0, True, False, -1, math.nan, math.nan)

        if self._phase == "surfacing" and t_s >= self._surface_until_s:
            self._phase = "transit"
            self._last_update_s = -math.inf  # revise the leg now, with the surfacing's fixes in the map
        if self._phase == "transit" and t_s - self._last_update_s >= self._update_interval_s:
            self._last_update_s = t_s
            revised = self.planner.revise(belief, self.coverage_map, pose_cov=pose_cov)
            if revised is None:
                self._phase = "done"
                return self._emit(t_s, belief.yaw_rad, 0.0, True, False, -1, math.nan, math.nan)
            leg = revised
        if self._phase in ("transit", "surfacing"):
            self._advance_transit(t_s, belief, leg)
        if self._phase == "leg":
            if t_s - self._last_update_s >= self._update_interval_s:
                self._last_update_s = t_s
                leg = self.planner.update(belief, self.coverage_map, pose_cov=pose_cov) or leg
            along, _ = track_errors(belief.east_m, belief.north_m, leg)
            if along >= leg.length_m:
                nxt = self._end_leg(t_s, belief, pose_cov)
                if nxt is None:
                    return self._emit(t_s, belief.yaw_rad, 0.0, True, False, -1, math.nan, math.nan)
                leg = nxt

        along, cross = track_errors(belief.east_m, belief.north_m, leg)
        dt = 0.0 if self._t_prev_s is None else max(t_s - self._t_prev_s, 0.0)
        self._t_prev_s = t_s
        if self._phase == "leg" or self._stage == "line":
            if self._phase == "leg" and abs(cross) < _ILOS_ACTIVE_M:
                self._integrate(cross, dt)
            yaw = los_yaw(
                belief.east_m,
                belief.north_m,
                leg,
                self._pc.lookahead_m,
                integral_m=_ILOS_KAPPA * self._e_int_m,
            )
            if self._phase == "leg" and self._recording:
                # Recording on this leg already: a correction (a global update moved the estimate across
                # track) is flown out within the tolerance, not as a turn that would stop the sonar.
                yaw = belief.yaw_rad + _clip(wrap_angle(yaw - belief.yaw_rad), self._tol_rad * _HOLD_FRACTION)
        else:
            ae, an = self._approach_point(leg)
            yaw = math.atan2(an - belief.north_m, ae - belief.east_m)
        # The sonar data are usable while the vehicle holds its commanded heading on the leg. The heading is
        # compared with the command, not with the leg: in a cross current the vehicle crabs (0.2 m/s across
        # at 1 m/s is 11 degrees) and still images a clean straight swath.
        recording = self._phase == "leg" and abs(wrap_angle(belief.yaw_rad - yaw)) <= self._tol_rad
        return self._emit(
            t_s, yaw, self._speed, self._phase == "surfacing", recording, leg.index, along, cross
        )

    # -------------------------------------------------------------------------------- internals

    def _approach_point(self, leg: Leg) -> tuple[float, float]:
        """On the extension of the leg's first segment, ``approach_m`` before its start."""
        (e0, n0), (e1, n1) = (
            leg.waypoints_en_m[:2]
            if not leg.straight
            else ((leg.start_east_m, leg.start_north_m), (leg.end_east_m, leg.end_north_m))
        )
        length = math.hypot(e1 - e0, n1 - n0)
        de, dn = (e1 - e0) / length, (n1 - n0) / length
        return e0 - self._approach_m * de, n0 - self._approach_m * dn

    def _integrate(self, cross_m: float, dt_s: float) -> None:
        """Integral LOS: d(e_int)/dt = L U e / ((e + κ e_int)² + L²), clamped (anti-windup)."""
        lookahead = self._pc.lookahead_m
        ei = self._e_int_m + dt_s * lookahead * self._speed * cross_m / (
            (cross_m + _ILOS_KAPPA * self._e_int_m) ** 2 + lookahead**2
        )
        limit = lookahead * math.tan(_ILOS_MAX_CRAB_RAD) / _ILOS_KAPPA
        self._e_int_m = _clip(ei, limit)

    def _advance_transit(self, t_s: float, belief: PoseBelief, leg: Leg) -> None:
        """Approach-point pursuit, then the line, then the leg once past its start (not while surfacing)."""
        surfacing = self._phase == "surfacing"
        along, cross = track_errors(belief.east_m, belief.north_m, leg)
        if self._stage == "approach" and not surfacing:
            ae, an = self._approach_point(leg)
            near_point = math.hypot(ae - belief.east_m, an - belief.north_m) < self._capture_m
            on_line = along >= -self._approach_m and abs(cross) < self._capture_m
            # Arriving against the leg (or while circling), circle the point until no longer against it.
            aligned = abs(wrap_angle(belief.yaw_rad - leg.yaw_rad)) < _CAPTURE_ALIGN_RAD
            if (near_point or on_line) and aligned:
                self._stage = "line"
        if self._stage == "line" and not surfacing and along >= 0.0:
            self._phase = "leg"
            self._last_update_s = t_s

    def _end_leg(
        self, t_s: float, belief: PoseBelief, pose_cov: npt.NDArray[np.float64] | None
    ) -> Leg | None:
        self.legs_completed += 1
        nxt = self.planner.next_leg(belief, self.coverage_map, pose_cov=pose_cov)
        if nxt is None:
            self._phase = "done"
            return None
        self._stage = "approach"
        self._e_int_m = 0.0
        if self.planner.surfaces_before(nxt.index):
            self._phase = "surfacing"
            self._surface_until_s = t_s + self._pc.surface_duration_s
        else:
            self._phase = "transit"
        return nxt

    def _emit(
        self,
        t_s: float,
        yaw: float,
        speed: float,
        surface: bool,
        recording: bool,
        leg_index: int,
        along: float,
        cross: float,
    ) -> GuidanceOutput:
        ended = self._recording and not recording
        self._recording = recording
        return GuidanceOutput(
            t_s=t_s,
            yaw_rad=wrap_angle(yaw),
            speed_mps=speed,
            surface=surface,
            recording=recording,
            phase=self._phase,
            leg_index=leg_index,
            pass_ended=ended,
            along_track_m=along,
            cross_track_m=cross,
        )
