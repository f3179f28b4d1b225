"""Sliding-window coverage estimation (paper, Algorithm 2) over the smoother and the coverage map.

Between global updates only the newest segment updates the map, with the newest pose's belief
(Algorithm 1). On a global update (a GPS fix now; ranges in the fleet) the smoother re-estimates its window
and picks the new window start t_sw; the map is restored to its snapshot at the old t_sw and recomputed
forward with the new means and marginal covariances, a snapshot is taken when the replay passes the new
t_sw, and the smoother marginalises everything older. Because the smoother decides t_sw before the map is
replayed, one replay both refreshes the map and stores the state at the new window start.

When the smoother's window cap marginalises keyframes between global updates, the snapshot follows: the
segments leaving the window are applied to it with the beliefs the map holds for them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from vehicle_agent.beliefs import Odometry, PoseBelief, PositionFix
from vehicle_agent.coverage_map import CoverageMap, MapSnapshot, TrackArrays
from vehicle_agent.smoother import TrajectorySmoother

__all__ = ["CoverageEstimator", "UpdateStats"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class UpdateStats:
    """What one global update did: the window before and after, and the poses replayed into the map."""

    window_start_before: int
    window_start: int
    replayed_segments: int
    keyframes: int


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
        # The beliefs the map holds for keyframes snap_k .. newest (what their segments were applied with).
        self._applied: list[PoseBelief] = [smoother.belief(0)]
        self.updates: list[UpdateStats] = []

    @property
    def newest(self) -> int:
        return self.smoother.num_keyframes - 1

    def belief(self, k: int | None = None) -> PoseBelief:
        return self.smoother.belief(self.newest if k is None else k)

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
            self.coverage.record_segment(self._applied[prev - self._snap_k], b)
        return k

    def _advance_snapshot(self, new: int) -> None:
        """Move the map snapshot from the window start ``_snap_k`` forward to keyframe ``new``."""
        old = self._snap_k
        live = self.coverage.snapshot()
        self.coverage.restore(self._snap)
        beliefs = tuple(self._applied[: new - old + 1])
        if self.coverage.cfg.pass_credit == "per-pass":
            track = TrackArrays.from_beliefs(beliefs)
            self.coverage.record_track(track, np.array(self._recorded[old + 1 : new + 1], dtype=np.bool_))
            if any(self._pass_end[old + 1 : new + 1]):
                self.coverage.end_pass()
            snap = self.coverage.snapshot()
        else:
            _, snap = self._replay_samples(old, new, beliefs)
        self.coverage.restore(live)
        self._snap, self._snap_k = snap, new
        del self._applied[: new - old]
        _log.debug("window cap: map snapshot moved from keyframe %d to %d", old, new)

    def add_position_fix(self, fix: PositionFix) -> None:
        self.smoother.add_position_fix(self.newest, fix)

    def global_update(self, *, max_window_start: int | None = None) -> UpdateStats | None:
        """Re-estimate, recompute coverage from the window start, move the window (Algorithm 2)."""
        upd = self.smoother.optimize(max_window_start=max_window_start)
        if upd is None:
            return None
        old, new = upd.window_start_before, upd.window_start
        if old != self._snap_k:  # pragma: no cover - invariant
            raise RuntimeError(f"map snapshot at keyframe {self._snap_k} but window started at {old}")
        beliefs = upd.beliefs
        self.coverage.restore(self._snap)
        if self.coverage.cfg.pass_credit == "per-pass":
            replayed, snap = self._replay_runs(old, new, beliefs)
        else:
            replayed, snap = self._replay_samples(old, new, beliefs)
        self._snap, self._snap_k = snap, new
        self._applied = list(beliefs[new - old :])
        stats = UpdateStats(old, new, replayed, len(beliefs))
        self.updates.append(stats)
        _log.debug("global update: window %d -> %d, %d segments replayed", old, new, replayed)
        return stats

    def _replay_runs(self, old: int, new: int, beliefs: tuple[PoseBelief, ...]) -> tuple[int, MapSnapshot]:
        """Per-pass replay of keyframes ``old .. old + len(beliefs) - 1`` in two sweeps, split at ``new``.

        Pass ends only restart per-sample crediting, so per-pass the window is one run of segments.
        """
        track = TrackArrays.from_beliefs(beliefs)
        rec = np.array(self._recorded[old + 1 : old + len(beliefs)], dtype=np.bool_)
        cut = new - old  # segments before the cut end at or before keyframe new
        self.coverage.record_track(_head(track, cut + 1), rec[:cut])
        if any(self._pass_end[old + 1 : new + 1]):
            self.coverage.end_pass()
        snap = self.coverage.snapshot()
        self.coverage.record_track(_tail(track, cut), rec[cut:])
        if any(self._pass_end[new + 1 : old + len(beliefs)]):
            self.coverage.end_pass()
        return int(rec.sum()), snap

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


def _head(track: TrackArrays, m: int) -> TrackArrays:
    return TrackArrays(track.east_m[:m], track.north_m[:m], track.yaw_rad[:m], track.cov_en_m2[:m])


def _tail(track: TrackArrays, i: int) -> TrackArrays:
    return TrackArrays(track.east_m[i:], track.north_m[i:], track.yaw_rad[i:], track.cov_en_m2[i:])
