"""Sliding-window coverage estimation (paper, Algorithm 2) over the smoother and the coverage map.

Between global updates only the newest segment updates the map, with the newest pose's belief
(Algorithm 1). On a global update (a GPS fix now; ranges in the fleet) the smoother re-estimates its window
and picks the new window start t_sw; the map is restored to its snapshot at the old t_sw and recomputed
forward with the new means and marginal covariances, a snapshot is taken when the replay passes the new
t_sw, and the smoother marginalises everything older. Because the smoother decides t_sw before the map is
replayed, one replay both refreshes the map and stores the state at the new window start.

When the smoother's window cap marginalises keyframes between global updates, the snapshot follows: the
segments leaving the window are applied to it with the beliefs the map holds for them.

Partial recompute (per-pass crediting): a global update moves most poses very little. A keyframe counts as
moved when its position moved, its yaw moved at the swath's edge (times the farthest reach), or its
position sigma changed (sqrt of the change of its covariance) by more than ``coverage.recompute_tolerance_m``.
The cells the segments next to a moved keyframe sweep, with the old beliefs and the new ones, are returned
to the snapshot and recomputed from every window segment that reaches them; every other cell keeps its
value. The map is then exactly the full recompute with beliefs that differ from the smoother's by at most
the tolerance at unmoved keyframes (so tolerance 0 gives the full recompute's map). When most of the
window moved (a GPS fix shifts a whole dead-reckoned leg), the window is replayed whole instead. For one reading at
cross-track sigma s, moving mu or s by d changes each level by at most ``2 m phi(0) d / s`` (m interval
ends of a level set, phi the standard normal density), and the MAX combination passes that on unchanged;
a cell at a pass's first or last beam line can still gain or lose a whole reading when that pose moves
(the swept area is not continuous there). ``tests/unit/vehicle_agent/test_coverage_estimator.py``
measures the effect against full recomputes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix
from vehicle_agent.coverage_map import CoverageMap, MapSnapshot, TrackArrays
from vehicle_agent.smoother import TrajectorySmoother, WindowTrack

__all__ = ["CoverageEstimator", "UpdateStats"]

_log = logging.getLogger(__name__)

F64Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class UpdateStats:
    """What one global update did: the window before and after, and the poses replayed into the map."""

    window_start_before: int
    window_start: int
    replayed_segments: int
    keyframes: int
    recomputed_cells: int = -1  # partial recompute: cells returned to the snapshot and recomputed (-1: all)


class _AppliedTrack:
    """The beliefs the map holds for keyframes ``first .. first + n - 1`` (what their segments were applied
    with), as growable arrays."""

    def __init__(self, first: int, b: PoseBelief) -> None:
        self.first = first
        self.n = 0
        self._a: F64Array = np.zeros((256, 7))  # t, east, north, yaw, cov ee, en, nn
        self.append(b)

    def append(self, b: PoseBelief) -> None:
        if self.n == self._a.shape[0]:
            grown = np.zeros((2 * self.n, 7))
            grown[: self.n] = self._a[: self.n]
            self._a = grown
        c = b.cov_en_m2
        self._a[self.n] = (b.t_s, b.east_m, b.north_m, b.yaw_rad, c[0, 0], c[0, 1], c[1, 1])
        self.n += 1

    def replace(self, first: int, track: WindowTrack, offset: int) -> None:
        """Hold rows ``offset..`` of ``track`` for keyframes ``first..``, and nothing else."""
        m = len(track) - offset
        if m > self._a.shape[0]:
            self._a = np.zeros((2 * m, 7))
        self._a[:m, 0] = track.t_s[offset:]
        self._a[:m, 1] = track.east_m[offset:]
        self._a[:m, 2] = track.north_m[offset:]
        self._a[:m, 3] = track.yaw_rad[offset:]
        self._a[:m, 4:7] = track.cov_en_m2[offset:]
        self.first, self.n = first, m

    def drop_front(self, count: int) -> None:
        self._a[: self.n - count] = self._a[count : self.n]
        self.n -= count
        self.first += count

    def arrays(self, k0: int, k1: int) -> TrackArrays:
        """Keyframes ``k0 .. k1 - 1``."""
        a = self._a[k0 - self.first : k1 - self.first]
        return TrackArrays(a[:, 1].copy(), a[:, 2].copy(), a[:, 3].copy(), a[:, 4:7].copy())

    def belief(self, k: int) -> PoseBelief:
        r = self._a[k - self.first]
        cov = np.array([[r[4], r[5]], [r[5], r[6]]])
        cov.flags.writeable = False
        return PoseBelief(float(r[0]), float(r[1]), float(r[2]), float(r[3]), cov)


class CoverageEstimator:
    """Couples a :class:`TrajectorySmoother` with a :class:`CoverageMap`.

    Owned by one thread (the vehicle agent's estimator loop).
    """

    def __init__(self, smoother: TrajectorySmoother, coverage: CoverageMap) -> None:
        self.smoother = smoother
        self.coverage = coverage
        # Per keyframe k: was the sonar recording over the segment (k-1, k); did a pass end after k.
        self._recorded: list[bool] = [False]
        self._pass_end: list[bool] = [False]
        self._snap: MapSnapshot = coverage.snapshot()
        self._snap_k = 0
        self._applied = _AppliedTrack(0, smoother.belief(0))
        self.updates: list[UpdateStats] = []

    @property
    def newest(self) -> int:
        return self.smoother.num_keyframes - 1

    def belief(self, k: int | None = None) -> PoseBelief:
        return self.smoother.belief(self.newest if k is None else k)

    @property
    def recorded_intervals(self) -> int:
        """How many keyframe intervals the sonar recorded over (the map was credited from)."""
        return sum(self._recorded)

    def add_keyframe(self, odo: Odometry, *, recording: bool) -> int:
        """Append a keyframe; if the sonar recorded over the interval, update the map from it (Algorithm 1)."""
        prev = self.newest
        k = self.smoother.add_odometry(odo)
        ended = self._recorded[-1] and not recording
        if ended:
            self.coverage.end_pass()
            self._pass_end[-1] = True
        self._recorded.append(recording)
        self._pass_end.append(False)
        b = self.smoother.belief(k)
        self._applied.append(b)
        if self.smoother.window_start > self._snap_k:  # the window cap marginalised its oldest keyframes
            self._advance_snapshot(self.smoother.window_start)
        if recording:
            self.coverage.record_segment(self._applied.belief(prev), b)
        return k

    def add_position_fix(self, fix: PositionFix) -> None:
        self.smoother.add_position_fix(self.newest, fix)

    def _advance_snapshot(self, new: int) -> None:
        """Move the map snapshot from the window start ``_snap_k`` forward to keyframe ``new``."""
        old = self._snap_k
        live = self.coverage.snapshot()
        self.coverage.restore(self._snap)
        if self.coverage.cfg.pass_credit == "per-pass":
            self.coverage.record_track(self._applied.arrays(old, new + 1), self._rec(old, new))
            if any(self._pass_end[old + 1 : new + 1]):
                self.coverage.end_pass()
            snap = self.coverage.snapshot()
        else:
            beliefs = tuple(self._applied.belief(k) for k in range(old, new + 1))
            _, snap = self._replay_samples(old, new, beliefs)
        self.coverage.restore(live)
        self._snap, self._snap_k = snap, new
        self._applied.drop_front(new - old)
        _log.debug("window cap: map snapshot moved from keyframe %d to %d", old, new)

    def global_update(self, *, max_window_start: int | None = None) -> UpdateStats | None:
        """Re-estimate, recompute coverage from the window start, move the window (Algorithm 2)."""
        upd = self.smoother.optimize(max_window_start=max_window_start)
        if upd is None:
            return None
        old, new = upd.window_start_before, upd.window_start
        if old != self._snap_k:  # pragma: no cover - invariant
            raise RuntimeError(f"map snapshot at keyframe {self._snap_k} but window started at {old}")
        track = upd.track
        cells = -1
        if self.coverage.cfg.pass_credit == "per-pass":
            replayed, cells, track = self._recompute_moved(old, new, track)
        else:
            self.coverage.restore(self._snap)
            replayed, snap = self._replay_samples(old, new, upd.beliefs)
            self._snap, self._snap_k = snap, new
        self._applied.replace(new, track, new - old)
        stats = UpdateStats(old, new, replayed, len(track), cells)
        self.updates.append(stats)
        _log.debug("global update: window %d -> %d, %d segments replayed", old, new, replayed)
        return stats

    def _recompute_moved(self, old: int, new: int, track: WindowTrack) -> tuple[int, int, WindowTrack]:
        """Per-pass recompute of the cells that moved; the new snapshot at ``new``.

        Returns (segments whose poses moved, cells recomputed, the beliefs the map now holds).
        """
        end = old + len(track) - 1
        before = self._applied.arrays(old, end + 1)
        moved = self._moved(before, track)
        held = WindowTrack(
            track.t_s,
            np.where(moved, track.east_m, before.east_m),
            np.where(moved, track.north_m, before.north_m),
            np.where(moved, track.yaw_rad, before.yaw_rad),
            np.where(moved[:, None], track.cov_en_m2, before.cov_en_m2),
        )
        rec = self._rec(old, end)
        seg = rec & (moved[:-1] | moved[1:])
        cov = self.coverage
        if 2 * int(seg.sum()) > int(rec.sum()):
            # Most of the window moved: one replay from the snapshot is cheaper, and gives the same map.
            cov.restore(self._snap)
            cov.record_track(_rows(held, 0, new - old + 1), rec[: new - old])
            if any(self._pass_end[old + 1 : new + 1]):
                cov.end_pass()
            snap = cov.snapshot()
            cov.record_track(_rows(held, new - old, len(held)), rec[new - old :])
            self._snap, self._snap_k = snap, new
            return int(seg.sum()), -1, held
        # The snapshot at the new window start: the old one with the segments up to it.
        live = cov.snapshot()
        cov.restore(self._snap)
        cov.record_track(_rows(held, 0, new - old + 1), rec[: new - old])
        if any(self._pass_end[old + 1 : new + 1]):
            cov.end_pass()
        snap = cov.snapshot()
        cov.restore(live)
        # The cells any moved segment sweeps, before and after, from the old snapshot and every segment.
        dirty = cov.cell_mask()
        cells = 0
        if seg.any():
            cov.mark_track(before, seg, dirty)
            cov.mark_track(held, seg, dirty)
            cells = cov.restore_cells(self._snap, dirty)
            cov.record_track(held, rec, only=dirty)
        self._snap, self._snap_k = snap, new
        return int(seg.sum()), cells, held

    def _moved(self, before: TrackArrays, after: WindowTrack) -> npt.NDArray[np.bool_]:
        """(m,) whether each keyframe's belief changed by more than ``coverage.recompute_tolerance_m``."""
        tol = self.coverage.cfg.recompute_tolerance_m
        d_cov = after.cov_en_m2 - before.cov_en_m2
        # A cross-track sigma (any heading) changes by |s1² − s2²| / (s1 + s2) <= ‖ΔΣ‖ / (√λmin1 + √λmin2),
        # and by at most √‖ΔΣ‖ (‖·‖ the Frobenius norm, the off-diagonal term counted twice).
        norm = np.sqrt(d_cov[:, 0] ** 2 + 2.0 * d_cov[:, 1] ** 2 + d_cov[:, 2] ** 2)
        floor = np.sqrt(_min_eig(before.cov_en_m2)) + np.sqrt(_min_eig(after.cov_en_m2))
        d_sigma = np.minimum(np.sqrt(norm), norm / np.maximum(floor, 1e-12))
        var = np.maximum(after.cov_en_m2[:, 0] + after.cov_en_m2[:, 2], before.cov_en_m2[:, 0] + before.cov_en_m2[:, 2])
        lever = self.coverage.model.max_range_m + 5.0 * np.sqrt(var) + 1.0
        d_yaw = np.abs((after.yaw_rad - before.yaw_rad + np.pi) % (2.0 * np.pi) - np.pi)
        d_pos = np.hypot(after.east_m - before.east_m, after.north_m - before.north_m) + lever * d_yaw
        moved: npt.NDArray[np.bool_] = (d_pos > tol) | (d_sigma > tol)
        return moved

    def _rec(self, k0: int, k1: int) -> npt.NDArray[np.bool_]:
        """Whether the sonar recorded over each segment (k, k + 1), k0 <= k < k1."""
        return np.array(self._recorded[k0 + 1 : k1 + 1], dtype=np.bool_)

    def _replay_samples(self, old: int, new: int, beliefs: tuple[PoseBelief, ...]) -> tuple[int, MapSnapshot]:
        """Per-sample replay, segment by segment (the sample positions carry over from one to the next)."""
        replayed = 0
        snap = self._snap if new == old else None
        for j in range(old + 1, old + len(beliefs)):
            if self._recorded[j]:
                self.coverage.record_segment(beliefs[j - 1 - old], beliefs[j - old])
                replayed += 1
            if self._pass_end[j]:
                self.coverage.end_pass()
            if j == new:
                snap = self.coverage.snapshot()
        if snap is None:  # pragma: no cover - new start is always within the replayed range
            raise RuntimeError(f"window start {new} outside the replayed keyframes {old}..{old + len(beliefs) - 1}")
        return replayed, snap


def _min_eig(cov: F64Array) -> F64Array:
    """(m,) smallest eigenvalue of (m, 3) symmetric 2x2 matrices (ee, en, nn), at least 0."""
    half_tr = 0.5 * (cov[:, 0] + cov[:, 2])
    disc = np.sqrt(np.maximum(0.25 * (cov[:, 0] - cov[:, 2]) ** 2 + cov[:, 1] ** 2, 0.0))
    out: F64Array = np.maximum(half_tr - disc, 0.0)
    return out


def _rows(track: WindowTrack, i0: int, i1: int) -> TrackArrays:
    return TrackArrays(track.east_m[i0:i1], track.north_m[i0:i1], track.yaw_rad[i0:i1], track.cov_en_m2[i0:i1])
