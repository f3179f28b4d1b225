"""What every part of the scene draws with: colours, heights, the coverage layers, and segment builders.

Pure functions of plain values (no viser). Segments are ``(k, 2, 3)`` float32 arrays of ``(start, end)``
points in the scene frame (x east, y north, z up, m), the layout of viser's line segments.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from shoreside.colormap import legend_html
from vehicle_agent.workspace import Workspace

__all__ = [
    "FATE_RGB",
    "FUTURE_LEGS",
    "LAYERS",
    "LAYER_BOTH",
    "LAYER_MEAN",
    "LAYER_P",
    "LAYER_TRUTH",
    "RANGE_RGB",
    "RGB",
    "VEHICLE_RGB",
    "Z_ICONS",
    "Z_LINES",
    "Z_MAP",
    "Z_TRUTH",
    "VehicleColours",
    "circle",
    "css_rgb",
    "ellipse",
    "legend_for",
    "nearest_segment",
    "plan_parts",
    "polyline_segments",
    "scene_bounds",
    "solid",
    "yaw_wxyz",
]

RGB = tuple[int, int, int]

VEHICLE_RGB: Final[tuple[RGB, ...]] = (
    (230, 80, 60), (60, 140, 230), (240, 170, 30), (170, 90, 220),
    (40, 190, 150), (230, 110, 180), (140, 140, 60), (90, 200, 230),
)
FATE_RGB: Final[dict[str, RGB]] = {
    "delivered": (40, 200, 80),
    "partial": (240, 170, 30),
    "range_only": (240, 210, 60),
    "dropped": (230, 40, 40),
}
RANGE_RGB: Final[dict[str, RGB]] = {
    "delivered": (40, 200, 80),  # measured here from the teammate's packet
    "acknowledged": (0, 200, 230),  # measured by the teammate from this vehicle's packet, reported back
}
Z_MAP, Z_TRUTH, Z_LINES, Z_ICONS = 0.0, 0.2, 0.5, 1.0
"""Heights of the scene's layers, m: maps under the truth under the lines under the icons."""
FUTURE_LEGS: Final = 2  # legs drawn after the current one (the planner projects the rest at its current spacing)
LAYER_P, LAYER_MEAN, LAYER_TRUTH, LAYER_BOTH = "estimate P(W ≥ w_th)", "mean confidence", "ground truth", "both"
LAYERS: Final[tuple[str, ...]] = (LAYER_P, LAYER_MEAN, LAYER_TRUTH, LAYER_BOTH)


class VehicleColours:
    """Each vehicle's colour, handed out from :data:`VEHICLE_RGB` in the order vehicles are first seen."""

    def __init__(self) -> None:
        self._colours: dict[str, RGB] = {}

    def of(self, vehicle: str) -> RGB:
        c = self._colours.get(vehicle)
        if c is None:
            c = self._colours[vehicle] = VEHICLE_RGB[len(self._colours) % len(VEHICLE_RGB)]
        return c


def css_rgb(c: RGB) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def solid(colour: RGB | npt.NDArray[Any], shape: tuple[int, ...]) -> npt.NDArray[np.uint8]:
    """One colour for every point of segments of ``shape`` (a read-only broadcast view)."""
    return np.broadcast_to(np.asarray(colour, np.uint8), shape)


def scene_bounds(workspaces: Mapping[str, Workspace]) -> tuple[float, float, float, float]:
    """``(east_min, east_max, north_min, north_max)`` of every workspace, m (a default box when none)."""
    if not workspaces:
        return (-100.0, 100.0, -100.0, 100.0)
    b = np.array([ws.bounds_m for ws in workspaces.values()])
    return (float(b[:, 0].min()), float(b[:, 1].max()), float(b[:, 2].min()), float(b[:, 3].max()))


def yaw_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    """The quaternion of a heading counter-clockwise from east: a rotation about +z (up)."""
    return (math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0))


def polyline_segments(pts: npt.NDArray[np.float64], z: float) -> npt.NDArray[np.float32]:
    """``(k, 2)`` points -> ``(k - 1, 2, 3)`` segments at height ``z``."""
    if len(pts) < 2:
        return np.zeros((0, 2, 3), np.float32)
    seg = np.zeros((len(pts) - 1, 2, 3), np.float32)
    seg[:, 0, :2] = pts[:-1]
    seg[:, 1, :2] = pts[1:]
    seg[:, :, 2] = z
    return seg


def nearest_segment(wp: npt.NDArray[np.float64], p: Sequence[float]) -> int:
    """Index ``i`` of the segment ``wp[i] -> wp[i + 1]`` nearest the point ``p``."""
    a, b = wp[:-1], wp[1:]
    d = b - a
    L2 = np.maximum((d**2).sum(axis=1), 1e-9)
    t = np.clip(((np.asarray(p) - a) * d).sum(axis=1) / L2, 0.0, 1.0)
    dist = ((a + t[:, None] * d - np.asarray(p)) ** 2).sum(axis=1)
    return int(np.argmin(dist))


def circle(e: float, n: float, r: float, z: float, k: int = 48) -> npt.NDArray[np.float32]:
    """A circle of radius ``r`` m about ``(e, n)`` as ``k`` segments (``k = 4``: a square, 6: a hexagon)."""
    a = np.linspace(0.0, 2.0 * math.pi, k + 1)
    return polyline_segments(np.stack([e + r * np.cos(a), n + r * np.sin(a)], axis=1), z)


def ellipse(e: float, n: float, cov: npt.NDArray[Any], z: float, sigmas: float = 2.0, k: int = 24) -> npt.NDArray[np.float32]:
    """The ``sigmas``-σ ellipse of a ``(2, 2)`` east/north covariance (m²) about ``(e, n)``, ``k`` segments."""
    c = np.asarray(cov, dtype=np.float64).reshape(2, 2)
    c = (c + c.T) / 2.0
    w, v = np.linalg.eigh(c)
    w = np.sqrt(np.clip(w, 0.0, None)) * sigmas
    a = np.linspace(0.0, 2.0 * math.pi, k + 1)
    pts = (v @ np.stack([w[0] * np.cos(a), w[1] * np.sin(a)])).T + np.array([e, n])
    return polyline_segments(pts, z)


def legend_for(layer: str, w_th: float) -> str:
    """The colour scale of a coverage layer, with the covered threshold marked."""
    if layer == LAYER_MEAN:
        return legend_html(
            "mean confidence E[W] per cell", threshold=(w_th - 0.5) / 0.5, ticks=("0.5", "0.625", "0.75", "0.875", "1")
        )
    if layer == LAYER_TRUTH:
        return legend_html("ground truth: covered (top), else confidence below w_th", threshold=0.5)
    return legend_html("P(W ≥ w_th) per cell", threshold=0.5)


def plan_parts(
    waypoints: npt.NDArray[np.float64], leg_starts: npt.NDArray[np.int64], current: int, done: bool
) -> tuple[list[npt.NDArray[np.float64]], list[npt.NDArray[np.float64]], list[npt.NDArray[np.float64]]]:
    """The plan's legs split into (flown, current, future) polylines, each ``(k, 2)``.

    Leg ``i`` is ``waypoints[leg_starts[i]:leg_starts[i + 1]]``; legs before ``current`` are flown; with no
    current leg (``current < 0``) every leg is flown when ``done``, else every leg is still to come.
    """
    bounds = [*(int(i) for i in leg_starts), len(waypoints)]
    legs = [waypoints[a:b] for a, b in itertools.pairwise(bounds)]
    if current < 0:
        return (legs, [], []) if done else ([], [], legs)
    return legs[:current], legs[current : current + 1], legs[current + 1 :]
