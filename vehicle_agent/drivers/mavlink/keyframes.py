"""MAVLink readings -> per-keyframe sensor frames, the same values the simulator gives the estimator."""

from __future__ import annotations

import bisect
import math
from collections import Counter, deque
from dataclasses import dataclass
from typing import Final

from fleet.errors import NonFiniteReading
from fleet.mavlink.codec import mavlink
from fleet.mavlink.config import DepthSource, DvlSource
from fleet.rejections import RejectionCounter
from vehicle_agent.beliefs import PositionFix, SensorFrame, wrap_angle, yaw_from_heading
from vehicle_agent.drivers.mavlink.decode import (
    Attitude,
    Depth,
    DvlDelta,
    DvlVelocity,
    GpsReading,
    Heartbeat,
    Reading,
)

__all__ = ["Keyframe", "KeyframeAccumulator"]

_TWO_PI: Final = 2.0 * math.pi
_TIME_EPS_S: Final = 1e-6  # times this close are the same instant (mapped times are good to milliseconds)
_SURFACE_TYPES: Final = frozenset({mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_TYPE_GROUND_ROVER})


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class Keyframe:
    """One keyframe interval's readings, as the estimator takes them.

    Attributes:
        frame: the interval's :class:`~vehicle_agent.beliefs.SensorFrame` (finite values only).
        dvl_gap_s: part of ``frame.dt_s`` with no DVL data, filled with the last velocity (s); the
            estimator should inflate the DVL variance of such a frame.
        dvl_samples: DVL messages in the interval.
    """

    frame: SensorFrame
    dvl_gap_s: float
    dvl_samples: int


class KeyframeAccumulator:
    """Readings -> :class:`Keyframe` values of about ``keyframe_s`` each, driven by the DVL's time line.

    Each DVL displacement is rotated into the local frame with the compass heading at its end (the frame
    MAVLink gives it in), summed, and at the end of the keyframe rotated back into the body frame at the
    keyframe's start, so ``dvl_body_mps * dt_s`` is the Pose2 between-translation the estimator's odometry
    model expects (see :mod:`simulation.vehicle`).

    Keyframes end on whole multiples of ``keyframe_s`` of the owner's clock (the mission clock), as the
    simulator's do: the DVL interval that straddles such a time is split there in proportion to time, and
    the keyframe closes at it, with its compass heading interpolated there, once a compass reading within
    ``max_heading_age_s`` and a depth are known. So the keyframes land on the TDMA slot starts (whole
    multiples of ``keyframe_s`` too), which is where the cooperative estimator sends its packets. The first
    keyframe runs from the first DVL interval's start to the grid time 0.5 to 1.5 ``keyframe_s`` later.
    A keyframe that waited past its grid time for a compass reading or a depth closes at the end of the
    DVL data when they come, off the grid; so do the keyframes around a long gap (below); the next one is
    back on the grid. A gap in the DVL data (a lost message) is filled with the last
    velocity and reported in :attr:`Keyframe.dvl_gap_s`. A gap longer than ``max_dvl_gap_s`` (a lost link,
    a reboot) is filled with no motion and closes the keyframe at its end, so it is not smeared into the
    next keyframe: the owner must give such a keyframe the uncertainty of unknown motion (its DVL variance
    from ``dvl_gap_s``). A GPS fix (GPS_RAW_INT
    with a 3D fix while at the surface) is moved to the keyframe's end along the DVL velocity and attached
    to it; at most one per keyframe and one per ``min_fix_interval_s``.

    Nothing non-finite ever leaves: a keyframe that would is dropped and counted.

    Not thread-safe: owned by the agent's thread.

    Args:
        keyframe_s: keyframe interval (s).
        gps_sigma_m: standard deviation given to every fix (the estimator's GPS model, m).
        dvl_source, depth_source, surface_depth_m, max_dvl_gap_s, max_heading_age_s: see
            :class:`MavlinkDriverConfig`.
        min_fix_interval_s: minimum time between fixes passed on (s).
        rejections: where non-finite keyframes are counted.
    """

    def __init__(
        self,
        *,
        keyframe_s: float,
        gps_sigma_m: float,
        dvl_source: DvlSource = "vision_position_delta",
        depth_source: DepthSource = "global_position",
        surface_depth_m: float = 0.5,
        min_fix_interval_s: float = 0.0,
        max_dvl_gap_s: float = 2.0,
        max_heading_age_s: float = 2.0,
        rejections: RejectionCounter | None = None,
    ) -> None:
        if not keyframe_s > 0:
            raise ValueError(f"keyframe_s must be > 0, got {keyframe_s!r}")
        self.keyframe_s = keyframe_s
        self.gps_sigma_m = gps_sigma_m
        self.dvl_source = dvl_source
        self.depth_source = depth_source
        self.surface_depth_m = surface_depth_m
        self.min_fix_interval_s = min_fix_interval_s
        self.max_dvl_gap_s = max_dvl_gap_s
        self.max_heading_age_s = max_heading_age_s
        self.rejections = rejections if rejections is not None else RejectionCounter("mavlink keyframes")
        self.stats: Counter[str] = Counter()
        self._head_t: deque[float] = deque(maxlen=512)
        self._head_h: deque[float] = deque(maxlen=512)
        self._depth: tuple[float, float] | None = None  # (t_s, depth_m)
        self._surface_vehicle = False
        self._fixes: list[PositionFix] = []
        self._last_fix_t = -math.inf
        self._start_heading: float | None = None
        # The open keyframe.
        self._t0: float | None = None
        self._h0 = 0.0
        self._t_last = 0.0
        self._k_end = 0  # the open keyframe ends at grid time _k_end * keyframe_s
        self._disp_e = 0.0
        self._disp_n = 0.0
        self._gap_s = 0.0
        self._samples = 0
        self._vel_en = (0.0, 0.0)
        self._prev_vel: tuple[float, float, float] | None = None  # (t_s, east, north) of the last speed estimate

    @property
    def start_heading_rad(self) -> float | None:
        """Compass heading at the start of the first keyframe (OdometryBuilder's ``initial_heading_rad``)."""
        return self._start_heading

    # -------------------------------------------------------------------------------- input

    def add(self, reading: Reading) -> list[Keyframe]:
        """Take one reading; return the keyframes it completes (usually none or one)."""
        if isinstance(reading, Attitude):
            return self._add_heading(reading)
        if isinstance(reading, Depth):
            if reading.source == self.depth_source:
                self._depth = (reading.t_s, reading.depth_m)
                return self._try_close()
            return []
        if isinstance(reading, DvlDelta):
            if self.dvl_source == "vision_position_delta":
                return self._add_delta(reading)
            return []
        if isinstance(reading, DvlVelocity):
            if self.dvl_source == "vision_speed_estimate":
                return self._add_velocity(reading)
            return []
        if isinstance(reading, GpsReading):
            self._add_gps(reading)
        elif isinstance(reading, Heartbeat) and reading.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self._surface_vehicle = reading.vehicle_type in _SURFACE_TYPES
        return []

    def _add_heading(self, a: Attitude) -> list[Keyframe]:
        if self._head_t and a.t_s <= self._head_t[-1]:
            self.stats["heading_out_of_order"] += 1
            return []
        self._head_t.append(a.t_s)
        self._head_h.append(a.heading_rad)
        return self._try_close()

    def heading_at(self, t_s: float) -> float | None:
        """Compass heading at ``t_s``, interpolated; None when no reading is within ``max_heading_age_s``."""
        ts = self._head_t
        if not ts:
            return None
        if t_s >= ts[-1]:
            return self._head_h[-1] if t_s - ts[-1] <= self.max_heading_age_s else None
        if t_s <= ts[0]:
            return self._head_h[0] if ts[0] - t_s <= self.max_heading_age_s else None
        i = bisect.bisect_right(ts, t_s)  # ts[i-1] <= t_s < ts[i]
        t_a, t_b = ts[i - 1], ts[i]
        if min(t_s - t_a, t_b - t_s) > self.max_heading_age_s:
            return None
        h_a, h_b = self._head_h[i - 1], self._head_h[i]
        if t_b - t_a > 2.0 * self.max_heading_age_s:  # a hole in the compass data: no interpolating across it
            return h_a if t_s - t_a <= t_b - t_s else h_b
        alpha = (t_s - t_a) / (t_b - t_a)
        return (h_a + alpha * wrap_angle(h_b - h_a)) % _TWO_PI

    def _open(self, t_s: float) -> bool:
        h = self.heading_at(t_s)
        if h is None:
            self.stats["dvl_before_heading"] += 1
            return False
        self._t0, self._h0, self._t_last = t_s, h, t_s
        self._set_end(t_s)
        self._disp_e = self._disp_n = self._gap_s = 0.0
        self._samples = 0
        if self._start_heading is None:
            self._start_heading = h
        return True

    def _set_end(self, t0: float) -> None:
        """The grid time a keyframe starting at ``t0`` ends at: 0.5 to 1.5 ``keyframe_s`` later (exactly one
        when ``t0`` is on the grid)."""
        self._k_end = math.floor(t0 / self.keyframe_s + 0.5) + 1

    @property
    def _t_end(self) -> float:
        return self._k_end * self.keyframe_s

    def _accumulate(self, t_from: float, t_to: float, de: float, dn: float) -> list[Keyframe]:
        """Add the displacement ``(de, dn)`` (local east, north, m) made from ``t_from`` to ``t_to`` (the open
        keyframe's ``_t_last``) and close the keyframes whose grid times it reaches, splitting it there in
        proportion to time."""
        out: list[Keyframe] = []
        while True:
            t_end = self._t_end
            if t_to > t_end + _TIME_EPS_S and t_from < t_end - _TIME_EPS_S and self._t_last < t_end - _TIME_EPS_S:
                frac = (t_end - t_from) / (t_to - t_from)
                self._disp_e += frac * de
                self._disp_n += frac * dn
                self._t_last = t_end
                closed = self._try_close()
                de, dn = (1.0 - frac) * de, (1.0 - frac) * dn
                t_from = t_end
                if closed:
                    out.extend(closed)
                    continue
            self._disp_e += de
            self._disp_n += dn
            self._t_last = t_to
            out.extend(self._try_close())
            return out

    def _fill_gap(self, t_start: float, vel_en: tuple[float, float]) -> tuple[bool, list[Keyframe]]:
        """Fill the open keyframe up to ``t_start`` at ``vel_en`` (or not at all when the gap is longer than
        ``max_dvl_gap_s``); (whether the gap was long, the keyframes it closed)."""
        gap = t_start - self._t_last
        long_gap = gap > self.max_dvl_gap_s
        self._gap_s += gap
        self.stats["dvl_gap_long" if long_gap else "dvl_gap_filled"] += 1
        if long_gap:  # a long gap's motion is unknown: no motion is the owner's prior to widen
            self._t_last = t_start
            return True, []
        return False, self._accumulate(self._t_last, t_start, vel_en[0] * gap, vel_en[1] * gap)

    def _add_delta(self, d: DvlDelta) -> list[Keyframe]:
        t_start = d.t_s - d.dt_s
        out: list[Keyframe] = []
        if self._t0 is None and not self._open(t_start):
            return out
        if d.t_s <= self._t_last + 1e-6:
            self.stats["dvl_stale"] += 1
            return out
        # Deltas that meet to within a quarter interval are contiguous: mapped times jitter by milliseconds.
        slack = 0.25 * d.dt_s
        share = 1.0
        if t_start > self._t_last + slack:
            # A lost message is filled in; a lost link gets a keyframe of its own, so the owner can give it
            # the uncertainty it deserves (Keyframe.dvl_gap_s).
            if t_start - self._t_last > self.max_dvl_gap_s:
                out.extend(self._try_close(force=True))  # what came before the gap
            long_gap, closed = self._fill_gap(t_start, self._vel_en)
            out.extend(closed)
            if long_gap:
                out.extend(self._try_close(force=True))
        elif t_start < self._t_last - slack:  # overlaps what is already counted: take the new part only
            self.stats["dvl_overlap"] += 1
            share = (d.t_s - self._t_last) / d.dt_s
        h_end = self.heading_at(d.t_s)
        yaw = yaw_from_heading(h_end if h_end is not None else self._h0)
        c, s = math.cos(yaw), math.sin(yaw)
        # Body frame at the delta's end (x forward, y left) -> local east, north.
        de = c * d.forward_m - s * d.left_m
        dn = s * d.forward_m + c * d.left_m
        self._vel_en = (de / d.dt_s, dn / d.dt_s)
        self._samples += 1
        out.extend(self._accumulate(self._t_last, d.t_s, share * de, share * dn))
        return out

    def _add_velocity(self, v: DvlVelocity) -> list[Keyframe]:
        prev, self._prev_vel = self._prev_vel, (v.t_s, v.east_mps, v.north_mps)
        if prev is None or v.t_s <= prev[0]:
            return []
        t_prev, e_prev, n_prev = prev
        if self._t0 is None and not self._open(t_prev):
            return []
        if v.t_s <= self._t_last + 1e-6:
            self.stats["dvl_stale"] += 1
            return []
        out: list[Keyframe] = []
        t_from = max(t_prev, self._t_last)
        if v.t_s - t_from > self.max_dvl_gap_s:  # too long between estimates to interpolate
            out.extend(self._try_close(force=True))  # what came before the gap
            out.extend(self._fill_gap(v.t_s, (e_prev, n_prev))[1])
            self._samples += 1
            out.extend(self._try_close(force=True))
            return out
        dt = v.t_s - t_from
        ve, vn = 0.5 * (e_prev + v.east_mps), 0.5 * (n_prev + v.north_mps)  # trapezoid
        self._vel_en = (ve, vn)
        self._samples += 1
        out.extend(self._accumulate(t_from, v.t_s, ve * dt, vn * dt))
        return out

    def _add_gps(self, g: GpsReading) -> None:
        if g.position_m is None:
            return
        at_surface = self._surface_vehicle or (
            self._depth is not None and self._depth[1] < self.surface_depth_m and abs(self._depth[0] - g.t_s) <= 5.0
        )
        if not at_surface:
            self.stats["gps_submerged"] += 1
            return
        self._fixes.append(PositionFix(t_s=g.t_s, east_m=g.position_m[0], north_m=g.position_m[1],
                                       sigma_m=self.gps_sigma_m))
        del self._fixes[:-16]

    # -------------------------------------------------------------------------------- output

    def _try_close(self, *, force: bool = False) -> list[Keyframe]:
        if self._t0 is None or self._t_last - self._t0 <= 1e-9:
            return []
        if not force and self._t_last < self._t_end - _TIME_EPS_S:
            return []
        if abs(self._t_last - self._t_end) <= _TIME_EPS_S:
            self._t_last = self._t_end  # exactly on the grid
        if self.heading_at(self._t_last) is None:
            self.stats["keyframe_waits_heading"] += 1
            return []
        if self._depth is None and not self._surface_vehicle:
            self.stats["keyframe_waits_depth"] += 1
            return []
        return self._close(self._t_last)

    def _close(self, t_end: float) -> list[Keyframe]:
        assert self._t0 is not None
        h_end = self.heading_at(t_end)
        dt = t_end - self._t0
        depth = self._depth[1] if self._depth is not None else 0.0
        yaw0 = yaw_from_heading(self._h0)
        c, s = math.cos(yaw0), math.sin(yaw0)
        # Local east, north -> body frame at the keyframe's start (x forward, y left).
        v_fwd = (c * self._disp_e + s * self._disp_n) / dt
        v_left = (-s * self._disp_e + c * self._disp_n) / dt
        fix = self._take_fix(self._t0, t_end, self._disp_e / dt, self._disp_n / dt)
        gap, samples = self._gap_s, self._samples
        self._t0, self._h0 = t_end, h_end if h_end is not None else self._h0
        self._set_end(t_end)
        self._disp_e = self._disp_n = self._gap_s = 0.0
        self._samples = 0
        values = [dt, v_fwd, v_left, depth] + ([fix.east_m, fix.north_m] if fix else [])
        if h_end is None or not _finite(h_end, *values):
            self.rejections.reject("keyframe_nonfinite", f"keyframe ending at {t_end:.2f} s",
                                   error=NonFiniteReading(f"keyframe ending at {t_end:.2f} s is not finite"))
            return []
        frame = SensorFrame(t_s=t_end, dt_s=dt, dvl_body_mps=(v_fwd, v_left), compass_heading_rad=h_end,
                            depth_m=depth, gps=fix)
        self.stats["keyframes"] += 1
        return [Keyframe(frame=frame, dvl_gap_s=gap, dvl_samples=samples)]

    def _take_fix(self, t0: float, t_end: float, ve: float, vn: float) -> PositionFix | None:
        """The newest fix in the keyframe, moved to its end at the keyframe's velocity over ground."""
        slack = 0.5
        usable = [f for f in self._fixes if t0 - slack <= f.t_s <= t_end + slack]
        self.stats["gps_stale"] += sum(1 for f in self._fixes if f.t_s < t0 - slack)
        self._fixes = [f for f in self._fixes if f.t_s > t_end + slack]
        if not usable:
            return None
        f = usable[-1]
        self.stats["gps_superseded"] += len(usable) - 1
        if f.t_s - self._last_fix_t < self.min_fix_interval_s:
            self.stats["gps_decimated"] += 1
            return None
        self._last_fix_t = f.t_s
        lag = t_end - f.t_s
        return PositionFix(t_s=t_end, east_m=f.east_m + ve * lag, north_m=f.north_m + vn * lag, sigma_m=f.sigma_m)
