"""What the NEES of an exactly consistent estimator looks like, mission by mission (for docs/results.md).

A linear dead-reckoning model of one vehicle on a boustrophedon (legs of ``leg_s`` seconds north and south
at 1 m/s, turns of ``turn_s`` seconds east), with the mission's own noise: DVL white noise per body axis,
a heading random walk, and a start drawn from the estimator's prior. Its errors are drawn from the very
model its covariance is propagated with, so it is consistent by construction. Each keyframe's position
NEES (2 dof) is tested against the 95 % chi-square band, as ``simulation.runner`` does for the real
estimator.

The point: a mission's keyframes are not independent draws. The error is a random walk, so it stays outside
the band for long stretches when it happens to be large, and the fraction of one mission's keyframes inside
the band spreads widely around 95 % even when the covariance is exact. Averages over missions (the overall
fraction inside, the mean NEES over missions) are the test of consistency; one mission's fraction is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["ConsistentReference", "consistent_reference"]

NEES_BAND_95 = (0.0506, 7.378)  # 2 dof, as in simulation.runner


@dataclass(frozen=True)
class ConsistentReference:
    """Per simulated mission: fraction of keyframes inside the 95 % band, and mean NEES.

    Attributes:
        inside: (missions,) fraction of keyframes inside the band.
        mean_nees: (missions,) each mission's mean NEES.
    """

    inside: npt.NDArray[np.float64]
    mean_nees: npt.NDArray[np.float64]

    def expected_worst(self, n: int, rng: np.random.Generator, draws: int = 2000) -> float:
        """The expected lowest fraction inside among ``n`` missions."""
        return float(np.mean([rng.choice(self.inside, n).min() for _ in range(draws)]))

    def mean_nees_quantile(self, n: int, q: float, rng: np.random.Generator, draws: int = 2000) -> float:
        """The ``q`` quantile of the mean NEES over ``n`` missions (each mission's mean, averaged)."""
        return float(np.quantile([rng.choice(self.mean_nees, n).mean() for _ in range(draws)], q))


def _headings(duration_s: int, leg_s: int, turn_s: int) -> npt.NDArray[np.float64]:
    """Direction of travel per second (rad, counter-clockwise from east): north, east, south, east, ..."""
    out: list[float] = []
    north = True
    while len(out) < duration_s:
        out += [math.pi / 2 if north else -math.pi / 2] * leg_s + [0.0] * turn_s
        north = not north
    return np.array(out[:duration_s])


def consistent_reference(
    *,
    missions: int = 400,
    duration_s: int = 4000,
    dvl_sigma_mps: float = 0.02,
    heading_rw_deg_per_sqrt_s: float = 0.06,
    prior_sigma_m: float = 1.0,
    prior_sigma_deg: float = 0.5,
    leg_s: int = 310,
    turn_s: int = 20,
    seed: int = 1,
) -> ConsistentReference:
    """Simulate ``missions`` dead-reckoned missions of ``duration_s`` 1 s keyframes (see the module docstring)."""
    rng = np.random.default_rng(seed)
    q_h = math.radians(heading_rw_deg_per_sqrt_s) ** 2
    h0 = math.radians(prior_sigma_deg)
    e = np.column_stack([rng.standard_normal((missions, 2)) * prior_sigma_m, rng.standard_normal(missions) * h0])
    cov = np.diag([prior_sigma_m**2, prior_sigma_m**2, h0**2])
    inside = np.zeros(missions)
    total = np.zeros(missions)
    lo, hi = NEES_BAND_95
    for psi in _headings(duration_s, leg_s, turn_s):
        c, s = math.cos(psi), math.sin(psi)
        f = np.array([[1.0, 0.0, -s], [0.0, 1.0, c], [0.0, 0.0, 1.0]])  # 1 m per keyframe; heading error moves it sideways
        rot = np.array([[c, -s], [s, c]])
        q = np.zeros((3, 3))
        q[:2, :2] = dvl_sigma_mps**2 * (rot @ rot.T)
        q[2, 2] = q_h
        w = rng.standard_normal((missions, 3))
        e = e @ f.T
        e[:, :2] += (w[:, :2] * dvl_sigma_mps) @ rot.T
        e[:, 2] += w[:, 2] * math.sqrt(q_h)
        cov = f @ cov @ f.T + q
        nees = np.einsum("mi,ij,mj->m", e[:, :2], np.linalg.inv(cov[:2, :2]), e[:, :2])
        total += nees
        inside += (nees >= lo) & (nees <= hi)
    return ConsistentReference(inside / duration_s, total / duration_s)
