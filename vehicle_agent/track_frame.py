"""The boustrophedon track frame over a convex workspace, and the survey leg (straight or a gentle polyline).

Track frame. ``a`` is the unit vector along the track heading (``PlannerConfig.track_heading_deg``, a compass
heading), ``n`` the unit normal; a point p (east, north) has along-track ``u = a·p`` and cross-track
``v = n·p`` (m). ``n``'s sign is chosen so that the sweep advances in +v from the polygon side nearest the
vehicle start. A leg at offset v spans the polygon's extent in u over the strip between the previous leg and
this one, extended by the turn margin at both ends so that the vehicle turns outside the workspace; legs
alternate direction and the first starts at the end nearer the vehicle.

A leg of the adaptive planner is not a straight line but a polyline whose offset v varies along u (a
gently tilted or curved track, slope at most the feedback rate of 0.1 m per m). :class:`Leg` keeps its
vertices in the local frame; :meth:`Leg.lateral_profile` gives them in the leg's own chord frame (along the
chord from start to end, lateral positive to the left), which is all the guidance needs.

No I/O; the values are immutable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from vehicle_agent.beliefs import yaw_from_heading

__all__ = ["Leg", "TrackFrame"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Leg:
    """One survey leg in the local frame (x east, y north, metres).

    Attributes:
        index: 0 for the first leg of the survey.
        v_m: cross-track offset of the leg in the planner's track frame; for a polyline leg the mean offset
            over the workspace (the figure spacings are computed from).
        direction: +1 when the leg runs along +u (the track heading), -1 against it.
        start_east_m, start_north_m, end_east_m, end_north_m: the ends, outside the workspace by the
            turn margin.
        projected: True for legs of ``SurveyPlanner.planned_tracks`` not yet planned for real.
        waypoints_en_m: the polyline's vertices (east, north) in the order of travel, the start first and
            the end last; empty for a straight leg.
    """

    index: int
    v_m: float
    direction: int
    start_east_m: float
    start_north_m: float
    end_east_m: float
    end_north_m: float
    projected: bool = False
    waypoints_en_m: tuple[tuple[float, float], ...] = ()
    # lateral_profile's arrays (read-only), made on the first call: guidance asks for them several times a
    # keyframe, and turning a hundred vertices into arrays each time was 3 % of a mission's wall time.
    _profile: tuple[FloatArray, FloatArray] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def yaw_rad(self) -> float:
        """Direction of the chord from start to end, counter-clockwise from east."""
        return math.atan2(self.end_north_m - self.start_north_m, self.end_east_m - self.start_east_m)

    @property
    def length_m(self) -> float:
        """Length of the chord from start to end."""
        return math.hypot(self.end_east_m - self.start_east_m, self.end_north_m - self.start_north_m)

    @property
    def straight(self) -> bool:
        return len(self.waypoints_en_m) <= 2

    def lateral_profile(self) -> tuple[FloatArray, FloatArray]:
        """The vertices in the chord frame: (along_m, left_m), both (k,), along ascending from 0 to length.

        ``left_m`` is the signed distance of each vertex from the chord, positive to the left of travel; both
        ends lie on the chord (left 0). A straight leg gives ``([0, length], [0, 0])``. The arrays are
        read-only (made once per leg).
        """
        if self._profile is not None:
            return self._profile
        length = self.length_m
        if self.straight or length <= 0.0:
            along, left = np.array([0.0, length]), np.zeros(2)
        else:
            de = (self.end_east_m - self.start_east_m) / length
            dn = (self.end_north_m - self.start_north_m) / length
            pts = np.asarray(self.waypoints_en_m, dtype=np.float64)
            re, rn = pts[:, 0] - self.start_east_m, pts[:, 1] - self.start_north_m
            along = np.maximum.accumulate(de * re + dn * rn)
            left = de * rn - dn * re
        along.flags.writeable = False
        left.flags.writeable = False
        object.__setattr__(self, "_profile", (along, left))
        return along, left


class TrackFrame:
    """The (u along-track, v cross-track) frame of a boustrophedon survey over a convex polygon.

    Args:
        polygon: vertices (east, north) in metres, either orientation.
        track_heading_deg: compass heading of the tracks (clockwise from north; 0 = tracks run N-S).
        start_east_m, start_north_m: where the vehicle starts; the sweep begins at the nearer side.
    """

    def __init__(
        self,
        polygon: Sequence[tuple[float, float]],
        track_heading_deg: float,
        start_east_m: float,
        start_north_m: float,
    ) -> None:
        yaw = yaw_from_heading(math.radians(track_heading_deg))  # compass heading -> yaw from east
        self.along: tuple[float, float] = (math.cos(yaw), math.sin(yaw))
        nrm = (math.sin(yaw), -math.cos(yaw))  # to the right of the along-track axis
        pts = np.asarray(polygon, dtype=np.float64)
        v = pts @ np.array(nrm)
        v_start = nrm[0] * start_east_m + nrm[1] * start_north_m
        if abs(v_start - v.max()) < abs(v_start - v.min()):
            nrm = (-nrm[0], -nrm[1])
        self.normal: tuple[float, float] = nrm
        self.polygon_uv: FloatArray = np.stack(self.to_uv(pts[:, 0], pts[:, 1]), axis=1)
        self.u_min = float(self.polygon_uv[:, 0].min())
        self.u_max = float(self.polygon_uv[:, 0].max())
        self.v_min = float(self.polygon_uv[:, 1].min())
        self.v_max = float(self.polygon_uv[:, 1].max())
        u_start, _ = self.to_uv(start_east_m, start_north_m)
        # The first leg starts at the u-end nearer the vehicle.
        self.first_direction = (
            1 if abs(float(u_start) - self.u_min) <= abs(float(u_start) - self.u_max) else -1
        )

    def to_uv(self, east_m: npt.ArrayLike, north_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Local (east, north) to track-frame (u, v), metres."""
        e = np.asarray(east_m, dtype=np.float64)
        n = np.asarray(north_m, dtype=np.float64)
        a, nr = self.along, self.normal
        return a[0] * e + a[1] * n, nr[0] * e + nr[1] * n

    def to_en(self, u_m: float, v_m: float) -> tuple[float, float]:
        """Track-frame (u, v) to local (east, north), metres."""
        a, nr = self.along, self.normal
        return u_m * a[0] + v_m * nr[0], u_m * a[1] + v_m * nr[1]

    def chord(self, v_m: float) -> tuple[float, float] | None:
        """The polygon's (u_lo, u_hi) at cross-track offset ``v_m``; None outside the polygon."""
        p = self.polygon_uv
        us: list[float] = []
        for i in range(len(p)):
            (u0, v0), (u1, v1) = p[i], p[(i + 1) % len(p)]
            if abs(v0 - v_m) <= 1e-9:
                us.append(float(u0))
            if (v0 - v_m) * (v1 - v_m) < 0.0:
                t = (v_m - v0) / (v1 - v0)
                us.append(float(u0 + t * (u1 - u0)))
        return (min(us), max(us)) if us else None

    def u_extent(self, v0_m: float, v1_m: float) -> tuple[float, float]:
        """The polygon's extent in u over the strip of offsets between ``v0_m`` and ``v1_m``.

        The strip is clamped to the polygon's extent in v, so a track beyond the far edge gets the chord at
        that edge. For a convex polygon the extremes lie on the strip's borders or at vertices inside it.
        """
        lo = min(max(min(v0_m, v1_m), self.v_min), self.v_max)
        hi = max(min(max(v0_m, v1_m), self.v_max), self.v_min)
        us: list[float] = []
        for v in (lo, hi):
            c = self.chord(v)
            if c is not None:
                us.extend(c)
        p = self.polygon_uv
        inside = (p[:, 1] >= lo - 1e-9) & (p[:, 1] <= hi + 1e-9)
        us.extend(p[inside, 0].tolist())
        return min(us), max(us)

    def make_leg(
        self, index: int, v_m: float, direction: int, u_lo: float, u_hi: float, *, projected: bool = False
    ) -> Leg:
        """A straight leg at offset ``v_m`` from ``u_lo`` to ``u_hi`` (already including the turn margins)."""
        u0, u1 = (u_lo, u_hi) if direction > 0 else (u_hi, u_lo)
        e0, n0 = self.to_en(u0, v_m)
        e1, n1 = self.to_en(u1, v_m)
        return Leg(index, float(v_m), int(direction), e0, n0, e1, n1, projected)

    def make_polyline_leg(
        self, index: int, knots_u_m: FloatArray, knots_v_m: FloatArray, direction: int, v_mean_m: float
    ) -> Leg:
        """A leg through the track-frame vertices (u, v), ``knots_u_m`` ascending (its ends are the leg's ends).

        Straight (two vertices) when every knot has the same offset.
        """
        u = np.asarray(knots_u_m, dtype=np.float64)
        v = np.asarray(knots_v_m, dtype=np.float64)
        if float(np.ptp(v)) <= 1e-9:
            return self.make_leg(index, float(v[0]), direction, float(u[0]), float(u[-1]))
        order = slice(None) if direction > 0 else slice(None, None, -1)
        pts = tuple(self.to_en(float(a), float(b)) for a, b in zip(u[order], v[order], strict=True))
        (e0, n0), (e1, n1) = pts[0], pts[-1]
        return Leg(index, float(v_mean_m), int(direction), e0, n0, e1, n1, False, pts)

    def leg_u(self, leg: Leg) -> tuple[float, float]:
        """(u_start, u_end) of a leg."""
        us, _ = self.to_uv(leg.start_east_m, leg.start_north_m)
        ue, _ = self.to_uv(leg.end_east_m, leg.end_north_m)
        return float(us), float(ue)

    def leg_offsets(self, leg: Leg, u_m: FloatArray) -> FloatArray:
        """The leg's offset v at along-track positions ``u_m`` (any shape), constant beyond its ends."""
        if leg.straight:
            _, v0 = self.to_uv(leg.start_east_m, leg.start_north_m)
            out: FloatArray = np.full(np.shape(u_m), float(v0))
            return out
        pts = np.asarray(leg.waypoints_en_m, dtype=np.float64)
        uu, vv = self.to_uv(pts[:, 0], pts[:, 1])
        if uu[0] > uu[-1]:
            uu, vv = uu[::-1], vv[::-1]
        res: FloatArray = np.interp(u_m, uu, vv)
        return res
