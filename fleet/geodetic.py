"""The mission's local frame on the Earth: geodetic (WGS84 lat, lon) <-> local east, north, through pymap3d.

Frames: the local frame is the project's 2-D frame, x east and y north (m), the ENU tangent plane of the
WGS84 ellipsoid at a configured origin. Heights are not used: both the point and the origin are taken at
ellipsoid height 0 (a survey is 2-D; the vertical is depth, measured by pressure), which over a survey
area of a few km changes nothing that matters horizontally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import pymap3d

__all__ = ["DEFAULT_SIM_ORIGIN_DEG", "LocalGeodeticFrame"]

DEFAULT_SIM_ORIGIN_DEG: Final = (42.358456, -71.087589)
"""(lat, lon) used by simulations that name no origin: MOOS-IvP's customary Charles River origin."""

_EARTH_RADIUS_M: Final = 6_371_000.0  # only a starting point for to_geodetic's iteration


@dataclass(frozen=True, slots=True)
class LocalGeodeticFrame:
    """The local ENU frame around ``(origin_lat_deg, origin_lon_deg)``.

    Attributes:
        origin_lat_deg: latitude of the local origin (deg, WGS84, in [-89, 89]).
        origin_lon_deg: longitude of the local origin (deg, WGS84, in [-180, 180]).
    """

    origin_lat_deg: float
    origin_lon_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.origin_lat_deg) and -89.0 <= self.origin_lat_deg <= 89.0):
            raise ValueError(f"origin_lat_deg must be in [-89, 89], got {self.origin_lat_deg!r}")
        if not (math.isfinite(self.origin_lon_deg) and -180.0 <= self.origin_lon_deg <= 180.0):
            raise ValueError(f"origin_lon_deg must be in [-180, 180], got {self.origin_lon_deg!r}")

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Geodetic (deg) to local ``(east_m, north_m)``; NaN in gives NaN out."""
        e, n, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, 0.0, self.origin_lat_deg, self.origin_lon_deg, 0.0)
        return float(e), float(n)

    def to_geodetic(self, east_m: float, north_m: float) -> tuple[float, float]:
        """Local ``(east_m, north_m)`` to geodetic ``(lat_deg, lon_deg)`` at ellipsoid height 0.

        The inverse of :meth:`to_local` (to micrometres over tens of km): the point is looked for on the
        ellipsoid, which lies below the tangent plane by about d^2 / 2R, not on the plane itself.
        """
        up = -(east_m * east_m + north_m * north_m) / (2.0 * _EARTH_RADIUS_M)
        for _ in range(2):
            lat, lon, h = pymap3d.enu2geodetic(east_m, north_m, up, self.origin_lat_deg, self.origin_lon_deg, 0.0)
            up -= float(h)
        return float(lat), float(lon)
