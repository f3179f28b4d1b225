"""The dashboard's viser adapter: draws a :class:`~shoreside.state.FleetState` in the browser.

``app`` composes the parts; ``drawing`` holds the colours, heights, layers and segment builders;
``line_set`` the viser line-set wrapper; ``scene_paths`` every scene node's path; ``coverage_layers``,
``vehicles_view``, ``acoustic_traffic`` and ``pose_graph_view`` draw the scene; ``time_plot`` and ``panels``
the panel; ``fault_console`` the operator's controls over the channel; ``camera`` fits each browser's
first view to its canvas.
"""

from shoreside.ui.app import DashboardApp, DashboardSettings
from shoreside.ui.camera import PANEL_WIDTH_PX, CameraFit, view_for_canvas
from shoreside.ui.drawing import (
    LAYER_BOTH,
    LAYER_MEAN,
    LAYER_P,
    LAYER_TRUTH,
    LAYERS,
    VehicleColours,
    legend_for,
    plan_parts,
    scene_bounds,
)
from shoreside.ui.fault_console import FaultConsole
from shoreside.ui.line_set import LineSet
from shoreside.ui.panels import frame_table
from shoreside.ui.pose_graph_view import GraphSummary, graph_summary_html

__all__ = [
    "LAYERS",
    "LAYER_BOTH",
    "LAYER_MEAN",
    "LAYER_P",
    "LAYER_TRUTH",
    "PANEL_WIDTH_PX",
    "CameraFit",
    "DashboardApp",
    "DashboardSettings",
    "FaultConsole",
    "GraphSummary",
    "LineSet",
    "VehicleColours",
    "frame_table",
    "graph_summary_html",
    "legend_for",
    "plan_parts",
    "scene_bounds",
    "view_for_canvas",
]
