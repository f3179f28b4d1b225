"""Every viser scene node path of the dashboard, built in one place (house style 3).

Layout::

    /workspaces/<vehicle>   the workspace's outline, in the vehicle's colour
    /labels/<vehicle>       the vehicle's name at its workspace's north-west corner
    /maps/<vehicle>         the vehicle's coverage map image (P(W ≥ w_th) or the mean confidence)
    /truth/<vehicle>        the ground-truth coverage image of its workspace
    /vehicles/<vehicle>     the vehicle's icon at its estimated pose
    /overlay/<kind>         one line set per kind of overlay (``line_set.OVERLAY_THICKNESS_PX``)
"""

from __future__ import annotations

__all__ = ["label", "map_image", "overlay", "truth_image", "vehicle_icon", "workspace_outline"]


def workspace_outline(vehicle: str) -> str:
    return f"/workspaces/{vehicle}"


def label(vehicle: str) -> str:
    return f"/labels/{vehicle}"


def map_image(vehicle: str) -> str:
    return f"/maps/{vehicle}"


def truth_image(vehicle: str) -> str:
    return f"/truth/{vehicle}"


def vehicle_icon(vehicle: str) -> str:
    return f"/vehicles/{vehicle}"


def overlay(kind: str) -> str:
    return f"/overlay/{kind}"
