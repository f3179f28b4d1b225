"""What the smoother hands the coverage engine: beliefs of consecutive keyframes as arrays, and what one
global update changed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vehicle_agent.beliefs import PoseBelief

__all__ = ["GlobalUpdate", "WindowTrack"]

F64Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class WindowTrack:
    """Beliefs of consecutive keyframes as arrays (what the coverage engine replays).

    Attributes:
        t_s: (m,) times.
        east_m, north_m, yaw_rad: (m,) mean poses, local frame, yaw counter-clockwise from east.
        cov_en_m2: (m, 3) position covariance (east-east, east-north, north-north), local frame.
    """

    t_s: F64Array
    east_m: F64Array
    north_m: F64Array
    yaw_rad: F64Array
    cov_en_m2: F64Array

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def belief(self, i: int) -> PoseBelief:
        c = self.cov_en_m2[i]
        cov = np.array([[c[0], c[1]], [c[1], c[2]]])
        cov.flags.writeable = False
        return PoseBelief(
            t_s=float(self.t_s[i]), east_m=float(self.east_m[i]), north_m=float(self.north_m[i]),
            yaw_rad=float(self.yaw_rad[i]), cov_en_m2=cov,
        )


@dataclass(frozen=True, slots=True)
class GlobalUpdate:
    """What one global update changed, for the coverage engine to replay.

    Attributes:
        window_start_before: window start before the update; ``track`` row i is keyframe
            ``window_start_before + i``.
        window_start: the new window start t_sw (keyframes older than it were marginalised).
        track: beliefs of keyframes ``window_start_before .. n - 1`` after the update (before
            marginalisation, so the oldest ones are still the smoothed MAP estimates).
        information_gain_nats: (m,) entropy decrease of each of those poses' position, nats.
    """

    window_start_before: int
    window_start: int
    track: WindowTrack
    information_gain_nats: F64Array

    @property
    def beliefs(self) -> tuple[PoseBelief, ...]:
        """``track`` as one :class:`PoseBelief` per keyframe."""
        return tuple(self.track.belief(i) for i in range(len(self.track)))
