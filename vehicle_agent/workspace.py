"""The survey workspace: a convex polygon in the local frame and the grid cells whose centres lie in it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Workspace"]

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Workspace:
    """A convex polygon (x east, y north, metres) gridded into square cells of ``cell_m``.

    Attributes:
        polygon: the vertices, in order.
        cell_m: cell size.
        ix0, iy0: global index of the bounding box's first cell; the box spans ``shape`` cells.
        mask: (nx, ny) True where the cell centre lies inside the polygon.
    """

    polygon: tuple[tuple[float, float], ...]
    cell_m: float
    ix0: int
    iy0: int
    mask: BoolArray

    @classmethod
    def from_polygon(cls, polygon: Sequence[tuple[float, float]], cell_m: float) -> Workspace:
        pts = np.asarray(polygon, dtype=np.float64)
        ix0 = math.floor(pts[:, 0].min() / cell_m)
        iy0 = math.floor(pts[:, 1].min() / cell_m)
        ix1 = math.ceil(pts[:, 0].max() / cell_m)
        iy1 = math.ceil(pts[:, 1].max() / cell_m)
        ce = (np.arange(ix0, ix1) + 0.5) * cell_m
        cn = (np.arange(iy0, iy1) + 0.5) * cell_m
        ge, gn = np.meshgrid(ce, cn, indexing="ij")
        mask = contains(pts, ge, gn)
        return cls(tuple(map(tuple, pts.tolist())), cell_m, ix0, iy0, mask)

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def cell_count(self) -> int:
        return int(self.mask.sum())

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(east_min, east_max, north_min, north_max) of the cell box."""
        nx, ny = self.shape
        c = self.cell_m
        return (self.ix0 * c, (self.ix0 + nx) * c, self.iy0 * c, (self.iy0 + ny) * c)

    def contains(self, east_m: npt.ArrayLike, north_m: npt.ArrayLike) -> BoolArray:
        return contains(np.asarray(self.polygon), np.asarray(east_m, float), np.asarray(north_m, float))


def contains(pts: npt.NDArray[np.float64], e: npt.NDArray[np.float64], n: npt.NDArray[np.float64]) -> BoolArray:
    """Points inside (or on) a convex polygon given in either orientation."""
    inside_pos = np.ones(np.shape(e), dtype=bool)
    inside_neg = np.ones(np.shape(e), dtype=bool)
    m = len(pts)
    for i in range(m):
        (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % m]
        cross = (x1 - x0) * (n - y0) - (y1 - y0) * (e - x0)
        inside_pos &= cross >= -1e-9
        inside_neg &= cross <= 1e-9
    return inside_pos | inside_neg
