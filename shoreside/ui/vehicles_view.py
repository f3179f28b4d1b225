"""The vehicles in the scene: workspace outlines and labels, icons, true tracks, plans and surfacings.

The plan is split at the agent's own leg boundaries (:func:`~shoreside.ui.drawing.plan_parts`): the current
leg bright from the vehicle to its end, the next ``FUTURE_LEGS`` dimmer, the flown legs faint (when asked).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from shoreside.state import FleetState, VehicleState
from shoreside.ui import scene_paths
from shoreside.ui.drawing import (
    FUTURE_LEGS,
    Z_ICONS,
    Z_LINES,
    VehicleColours,
    circle,
    nearest_segment,
    plan_parts,
    polyline_segments,
    solid,
    yaw_wxyz,
)
from shoreside.ui.line_set import LineSet
from vehicle_agent.workspace import Workspace

__all__ = ["VehiclesView", "add_workspaces"]

Part = tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]
"""Segments ``(k, 2, 3)`` and their one colour ``(3,)`` uint8."""


def add_workspaces(server: Any, workspaces: Mapping[str, Workspace], colours: VehicleColours) -> None:
    """Outline each workspace in its vehicle's colour, its name at the north-west corner (drawn once)."""
    for name, ws in workspaces.items():
        poly = np.array((*ws.polygon, ws.polygon[0]), dtype=np.float64)
        server.scene.add_line_segments(
            scene_paths.workspace_outline(name), polyline_segments(poly, Z_LINES), colours.of(name),
            thickness=2.0, thickness_units="screen",
        )
        e0, _, _, n1 = ws.bounds_m
        server.scene.add_label(scene_paths.label(name), name, position=(e0 + 4.0, n1 + 6.0, Z_ICONS), font_screen_scale=1.2)


def _plan_by_legs(v: VehicleState, wp: npt.NDArray[np.float64], c: npt.NDArray[np.uint8], show_flown: bool) -> dict[str, list[Part]]:
    """The plan's flown, current and future parts from its leg boundaries."""
    assert v.plan is not None
    est = v.estimate()
    done = v.status is not None and v.status.done
    f, now, later = plan_parts(wp, np.asarray(v.plan.leg_starts), v.plan.track_index, done)
    flown = [(polyline_segments(leg, Z_LINES), (c * 0.3 + 60).astype(np.uint8)) for leg in f] if show_flown else []
    later = later[:FUTURE_LEGS]
    if now and est is not None:  # the current leg from where the vehicle is to its end
        leg = now[0]
        i = nearest_segment(leg, est[:2]) if len(leg) >= 2 else 0
        now = [np.vstack([[est[0], est[1]], leg[i + 1 :]])]
    return {
        "plans_flown": flown,
        "plans_current": [(polyline_segments(leg, Z_LINES + 0.1), c) for leg in now],
        "plans_future": [(polyline_segments(leg, Z_LINES), (c * 0.55).astype(np.uint8)) for leg in later],
    }


def _plan_polyline(v: VehicleState, wp: npt.NDArray[np.float64], c: npt.NDArray[np.uint8]) -> dict[str, list[Part]]:
    """An older sender's plan, one polyline: current is the segment the vehicle is nearest and the next."""
    est = v.estimate()
    i = nearest_segment(wp, est[:2]) if est is not None else 0
    head = wp[i + 1 : i + 3]
    if est is not None:
        head = np.vstack([[est[0], est[1]], head])
    return {
        "plans_current": [(polyline_segments(head, Z_LINES + 0.1), c)],
        "plans_future": [(polyline_segments(wp[min(i + 2, len(wp) - 1) :], Z_LINES), (c * 0.55).astype(np.uint8))],
    }


class VehiclesView:
    """Icons, tracks, plans and surfacings of every vehicle; used by the render thread only.

    Args:
        server: The viser server.
        lines: The overlay line sets by kind.
        colours: The vehicles' colours.
    """

    def __init__(self, server: Any, lines: Mapping[str, LineSet], colours: VehicleColours) -> None:
        self.server, self.lines, self.colours = server, lines, colours
        self._icons: dict[str, Any] = {}

    def draw_icon(self, v: VehicleState) -> None:
        """A triangle at the vehicle's estimated (else reported) position, pointing along its heading."""
        pose = v.estimate() or v.position()
        if pose is None:
            return
        e, n, yaw = pose
        icon = self._icons.get(v.name)
        if icon is None:
            verts = np.array([[9.0, 0.0, 0.0], [-6.0, 5.0, 0.0], [-6.0, -5.0, 0.0]], dtype=np.float32)
            icon = self.server.scene.add_mesh_simple(
                scene_paths.vehicle_icon(v.name), verts, np.array([[0, 1, 2]], dtype=np.uint32),
                color=self.colours.of(v.name), side="double", cast_shadow=False, receive_shadow=False,
                flat_shading=True,
            )
            self._icons[v.name] = icon
        icon.position = (e, n, Z_ICONS)
        icon.wxyz = yaw_wxyz(yaw)

    def draw_tracks(self, st: FleetState, *, show_tracks: bool, show_flown: bool) -> None:
        """The true tracks (when shown), every plan, and the last 30 surfacings of each vehicle."""
        segs, cols = [], []
        if show_tracks:
            for v in st.vehicles.values():
                if len(v.true_track) >= 2:
                    s = polyline_segments(np.array(v.true_track), Z_LINES)
                    segs.append(s)
                    cols.append(solid((235, 235, 235), s.shape))
        self.lines["true_tracks"].set_parts(segs, cols)
        parts: dict[str, list[Part]] = {"plans_flown": [], "plans_current": [], "plans_future": [], "surfacings": []}
        for v in st.vehicles.values():
            for key, more in self._plan(v, show_flown).items():
                parts[key] += more
            for _, e, n in v.surfacings[-30:]:
                parts["surfacings"].append((circle(e, n, 6.0, Z_ICONS, 12), np.array((255, 255, 255), np.uint8)))
        for key, kind in parts.items():
            drawn = [(seg, col) for seg, col in kind if len(seg)]
            self.lines[key].set_parts([seg for seg, _ in drawn], [solid(col, seg.shape) for seg, col in drawn])

    def _plan(self, v: VehicleState, show_flown: bool) -> dict[str, list[Part]]:
        p = v.plan
        if p is None or len(p.waypoints) < 2:
            return {}
        c = np.array(self.colours.of(v.name), np.uint8)
        wp = np.asarray(p.waypoints, dtype=np.float64)
        if len(p.leg_starts):
            return _plan_by_legs(v, wp, c, show_flown)
        return _plan_polyline(v, wp, c)
