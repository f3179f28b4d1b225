"""The dashboard's top-down view: where the camera goes, and where a world point lands on the screen.

The scene is the fleet's local frame (x east, y north, z up; viser's ``+z`` up). The camera looks straight
down, north up, from a height at which the whole fleet area fits the part of the canvas left of the
control panel (:func:`fit_view`, for a canvas of a given size in pixels; :func:`top_view`, for an aspect
ratio and the panel's share of the width). :func:`TopView.project` is the exact pinhole projection of
that camera (vertical field of view ``fov_rad``, as three.js and viser use), so a test can find a
workspace in a screenshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TopView", "fit_view", "top_view"]

FOV_RAD = 0.8
"""Vertical field of view of the dashboard camera, rad."""

MIN_FREE = 0.2
"""Least share of the canvas width the fleet is fitted into, however much the panel covers."""


@dataclass(frozen=True, kw_only=True, slots=True)
class TopView:
    """A straight-down camera over ``(center_east_m, center_north_m)`` at ``height_m``."""

    center_east_m: float
    center_north_m: float
    height_m: float
    fov_rad: float = FOV_RAD

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.center_east_m, self.center_north_m, self.height_m)

    @property
    def look_at(self) -> tuple[float, float, float]:
        return (self.center_east_m, self.center_north_m, 0.0)

    def pixels_per_m(self, viewport_h_px: float) -> float:
        return (viewport_h_px / 2.0) / (self.height_m * math.tan(self.fov_rad / 2.0))

    def project(self, east_m: float, north_m: float, viewport_w_px: float, viewport_h_px: float) -> tuple[float, float]:
        """Pixel ``(x right, y down)`` of a point on the sea floor plane (z = 0), for the canvas size given."""
        f = self.pixels_per_m(viewport_h_px)
        return (
            viewport_w_px / 2.0 + (east_m - self.center_east_m) * f,
            viewport_h_px / 2.0 - (north_m - self.center_north_m) * f,
        )


def top_view(
    bounds_m: tuple[float, float, float, float],
    *,
    aspect: float = 16 / 9,
    panel_fraction: float = 0.3,
    margin: float = 1.1,
    fov_rad: float = FOV_RAD,
) -> TopView:
    """A top view that fits ``(east_min, east_max, north_min, north_max)`` into a viewport of ``aspect`` (w/h).

    The control panel covers the right ``panel_fraction`` of the viewport (at most ``1 - MIN_FREE``), so
    the area is fitted into, and centred on, the part to its left, ``margin`` times its size.
    """
    e0, e1, n0, n1 = bounds_m
    free = max(1.0 - panel_fraction, MIN_FREE)
    half_h = max((n1 - n0) / 2.0, (e1 - e0) / 2.0 / (aspect * free), 1.0) * margin
    width_m = 2.0 * half_h * aspect
    return TopView(
        # the free part's centre is (1 - free) / 2 of the width left of the viewport's
        center_east_m=(e0 + e1) / 2.0 + (1.0 - free) * width_m / 2.0,
        center_north_m=(n0 + n1) / 2.0,
        height_m=half_h / math.tan(fov_rad / 2.0),
        fov_rad=fov_rad,
    )


def fit_view(
    bounds_m: tuple[float, float, float, float],
    *,
    canvas_w_px: float,
    canvas_h_px: float,
    panel_w_px: float,
    margin: float = 1.1,
    fov_rad: float = FOV_RAD,
) -> TopView:
    """A top view that frames ``bounds_m`` on a canvas of ``canvas_w_px`` x ``canvas_h_px``, in the part left
    of a panel ``panel_w_px`` wide at its right edge (see :func:`top_view`)."""
    return top_view(
        bounds_m,
        aspect=canvas_w_px / canvas_h_px,
        panel_fraction=panel_w_px / canvas_w_px,
        margin=margin,
        fov_rad=fov_rad,
    )
