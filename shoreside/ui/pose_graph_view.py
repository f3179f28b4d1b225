"""The pose-graph view: one chosen vehicle's graph in the scene, and its summary in the panel.

Drawn from the vehicle's :class:`~fleet.wire.messages.PoseGraph`: its poses in the sliding window with
2σ ellipses and the window start t_sw (a yellow square); its teammates' poses at communication times
joined by the odometry factors it received (the teammate's colour); the range factors between poses
still in the graph, coloured by how the range came; the packets to or from it that were lost (red); its
true track (white). The summary's ``fleet-graph`` element carries ``data-*`` counts (and the odometry
factors' end points, ``data-odometry-en``) that the browser tests read.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import PoseGraph
from shoreside.state import FleetState, VehicleState
from shoreside.ui.drawing import (
    FATE_RGB,
    RANGE_RGB,
    RGB,
    Z_ICONS,
    Z_LINES,
    VehicleColours,
    circle,
    css_rgb,
    ellipse,
    polyline_segments,
    solid,
)
from shoreside.ui.line_set import LineSet
from shoreside.ui.panels import HtmlPanel

__all__ = ["GraphSummary", "PoseGraphView", "graph_summary_html"]

Segments = list[npt.NDArray[np.float32]]
Colours = list[npt.NDArray[np.uint8]]


@dataclass(frozen=True, kw_only=True, slots=True)
class GraphSummary:
    """What the panel says about the graph drawn.

    Attributes:
        vehicle: Whose graph.
        poses: Poses in the window.
        t_sw_s: Start of the sliding window, mission s.
        teammate_poses: Teammates' poses in the graph.
        odometry_en: Each odometry factor drawn, ``[east_a, north_a, east_b, north_b]`` m (2 decimals).
        ranges: Range factors in the graph.
        ranges_drawn: Those between poses still in the graph (drawn).
        acknowledged: Ranges measured by the teammate from this vehicle's packet, reported back.
        trace_m2: Trace of the newest pose's position covariance, m² (NaN without poses).
    """

    vehicle: str
    poses: int
    t_sw_s: float
    teammate_poses: int
    odometry_en: list[list[float]]
    ranges: int
    ranges_drawn: int
    acknowledged: int
    trace_m2: float


def graph_summary_html(s: GraphSummary) -> str:
    """The ``fleet-graph`` summary: ``data-vehicle``, ``data-teammate-poses``, ``data-odometry``,
    ``data-odometry-en`` (JSON), ``data-ranges``, ``data-ranges-drawn``, ``data-acknowledged``; then the text."""
    name = html.escape(s.vehicle)
    n_odo = len(s.odometry_en)
    return (
        f'<div class="fleet-graph" style="font-size:0.8em" data-vehicle="{name}" '
        f'data-teammate-poses="{s.teammate_poses}" data-odometry="{n_odo}" '
        f'data-odometry-en="{html.escape(json.dumps(s.odometry_en))}" '
        f'data-ranges="{s.ranges}" data-ranges-drawn="{s.ranges_drawn}" data-acknowledged="{s.acknowledged}">'
        f"{name}: {s.poses} poses in the window from t_sw = {s.t_sw_s:.0f} s (yellow square), "
        f"2σ ellipses (white); {s.teammate_poses} teammate poses joined by {n_odo} odometry factors received "
        f"(teammate's colour); {s.ranges} ranges, {s.ranges_drawn} of them between poses still in the graph: "
        f'<span style="color:{css_rgb(RANGE_RGB["delivered"])}">■</span> from the teammate\'s packet '
        f'{s.ranges - s.acknowledged}, <span style="color:{css_rgb(RANGE_RGB["acknowledged"])}">■</span> from this '
        f"vehicle's, reported back {s.acknowledged}; red: packets lost; newest trace {s.trace_m2:.1f} m²</div>"
    )


@dataclass(frozen=True, slots=True)
class _Graph:
    """The graph's arrays as drawn: ``poses`` ``(n, 3)``, ``times`` ``(n,)`` s, ``teammate_poses`` ``(k, 4)``."""

    msg: PoseGraph
    poses: npt.NDArray[np.float64]
    times: npt.NDArray[np.float64]
    teammate_poses: npt.NDArray[np.float64]

    @classmethod
    def of(cls, g: PoseGraph) -> _Graph:
        return cls(
            g,
            np.asarray(g.poses, dtype=np.float64),
            np.asarray(g.times_s, dtype=np.float64),
            np.asarray(g.teammate_poses, dtype=np.float64),
        )


class PoseGraphView:
    """The chosen vehicle's pose graph (see the module docstring); drawn by the render thread only.

    Args:
        lines: The overlay line sets by kind (the ``graph_*`` ones are drawn here).
        colours: The vehicles' colours.
    """

    def __init__(self, lines: Mapping[str, LineSet], colours: VehicleColours) -> None:
        self.lines, self.colours = lines, colours
        self._shown: tuple[str, int, bool] | None = None

    def build(self, gui: Any, vehicles: Sequence[str]) -> None:
        """Add the vehicle choice, the odometry switch and the summary (in the caller's folder)."""
        names = tuple(vehicles) or ("-",)
        self._vehicle = gui.add_dropdown("vehicle", names, initial_value=names[0])
        self._show_odometry = gui.add_checkbox("teammates' odometry", initial_value=True)
        self.summary = HtmlPanel(gui.add_html(""))

    def _chosen(self, st: FleetState) -> str:
        """The vehicle chosen, after offering every vehicle the state knows (keeping the choice)."""
        names = tuple(st.vehicles)
        if names and tuple(self._vehicle.options) != names:
            current = self._vehicle.value
            self._vehicle.options = names
            if current in names:
                self._vehicle.value = current
        return str(self._vehicle.value)

    def draw(self, st: FleetState) -> None:
        """Redraw the chosen vehicle's graph if it, its truth or the odometry switch changed."""
        name = self._chosen(st)
        v = st.vehicles.get(name)
        if v is None or v.graph is None:
            return
        show_odo = bool(self._show_odometry.value)
        key = (name, v.versions["graph"] + 1000003 * v.versions["truth"] // 10, show_odo)
        if self._shown == key:
            return
        self._shown = key
        gr = _Graph.of(v.graph)
        self._draw_window(gr, np.array(self.colours.of(name), np.uint8))
        self.lines["graph_teammates"].set_parts(*self._teammate_parts(gr))
        odo, odo_c = self._odometry_parts(gr, show_odo)
        self.lines["graph_odometry"].set_parts(odo, odo_c)
        n_drawn = self._draw_ranges(st, name, gr)
        self._draw_lost(st, name)
        self._draw_true_track(v)
        g = v.graph
        self.summary.show(graph_summary_html(GraphSummary(
            vehicle=name,
            poses=len(gr.poses),
            t_sw_s=g.t_sw_s,
            teammate_poses=len(gr.teammate_poses),
            odometry_en=[[round(float(x), 2) for x in seg[0, :, :2].ravel()] for seg in odo],
            ranges=len(g.ranges),
            ranges_drawn=n_drawn,
            acknowledged=sum(f == "acknowledged" for f in g.range_fates),
            trace_m2=float(np.trace(g.cov_xy_m2[-1])) if len(g.cov_xy_m2) else float("nan"),
        )))

    def _draw_window(self, gr: _Graph, c: npt.NDArray[np.uint8]) -> None:
        """Own poses (the vehicle's colour), 2σ ellipses on up to 30 of them, the window start t_sw."""
        poses, g = gr.poses, gr.msg
        self.lines["graph_poses"].set(polyline_segments(poses[:, :2], Z_LINES + 0.3), c)
        ell = []
        if len(poses):
            idx = np.unique(np.linspace(0, len(poses) - 1, min(len(poses), 30)).astype(int))
            ell = [ellipse(poses[i, 0], poses[i, 1], g.cov_xy_m2[i], Z_LINES + 0.3) for i in idx]
        self.lines["graph_ellipses"].set_parts(ell, [solid((255, 255, 255), s.shape) for s in ell])
        win = []
        if len(gr.times):
            i = int(np.clip(np.searchsorted(gr.times, g.t_sw_s), 0, len(gr.times) - 1))
            win = [circle(poses[i, 0], poses[i, 1], 8.0, Z_ICONS, 4)]
        self.lines["graph_window"].set_parts(win, [solid((255, 255, 0), s.shape) for s in win])

    def _teammate_parts(self, gr: _Graph) -> tuple[Segments, Colours]:
        """Each teammate's poses as small hexagons in its colour."""
        g, tp = gr.msg, gr.teammate_poses
        tm: Segments = []
        tm_c: Colours = []
        for mate in sorted(set(g.teammates)):
            rows = tp[[i for i, t in enumerate(g.teammates) if t == mate]]
            col = np.array(self.colours.of(mate), np.uint8)
            if len(rows):
                crosses = np.concatenate([circle(r[1], r[2], 1.5, Z_LINES + 0.3, 6) for r in rows])
                if not len(g.odometry_teammates):  # an older sender: the poses joined in time order
                    s = polyline_segments(rows[np.argsort(rows[:, 0])][:, 1:3], Z_LINES + 0.3)
                    crosses = np.concatenate([s, crosses]) if len(s) else crosses
                tm.append(crosses)
                tm_c.append(solid(col, crosses.shape))
        return tm, tm_c

    def _odometry_parts(self, gr: _Graph, show: bool) -> tuple[Segments, Colours]:
        """One ``(1, 2, 3)`` segment per odometry factor between two teammate poses in the graph (if shown)."""
        g = gr.msg
        at = {(mate, float(r[0])): (float(r[1]), float(r[2])) for mate, r in zip(g.teammates, gr.teammate_poses, strict=False)}
        odo: Segments = []
        odo_c: Colours = []
        for mate, (t_a, t_b) in zip(g.odometry_teammates, np.asarray(g.odometry, dtype=np.float64), strict=False):
            a, b = at.get((mate, float(t_a))), at.get((mate, float(t_b)))
            if a is None or b is None or not show:
                continue
            seg = np.array([[[a[0], a[1], Z_LINES + 0.35], [b[0], b[1], Z_LINES + 0.35]]], np.float32)
            odo.append(seg)
            odo_c.append(solid(self.colours.of(mate), seg.shape))
        return odo, odo_c

    def _draw_ranges(self, st: FleetState, name: str, gr: _Graph) -> int:
        """The range factors whose own pose is in the window and whose teammate pose is in the graph; how many."""
        g, times, poses = gr.msg, gr.times, gr.poses
        rs: Segments = []
        rc: Colours = []
        fates = g.range_fates if len(g.range_fates) == len(g.ranges) else None
        for k, (row, mate) in enumerate(zip(np.asarray(g.ranges, dtype=np.float64), g.range_teammates, strict=False)):
            own_t, mate_t = float(row[0]), float(row[1])
            # a factor of the graph as it is: its own pose in the window, the teammate's pose still there
            if not len(times) or not times[0] - 0.5 <= own_t <= times[-1] + 0.5:
                continue
            cand = [r for r, t in zip(gr.teammate_poses, g.teammates, strict=False) if t == mate and abs(r[0] - mate_t) <= 0.5]
            if not cand:
                continue
            own = [float(np.interp(own_t, times, poses[:, 0])), float(np.interp(own_t, times, poses[:, 1]))]
            colour: RGB
            if fates is not None:
                colour = RANGE_RGB[fates[k]]
            else:  # an older sender: the fate of the teammate's packet, as the emulator reported it
                colour = FATE_RGB.get(st.copy_fate(mate, name, mate_t) or "delivered", (200, 200, 200))
            s = np.array([[[own[0], own[1], Z_LINES + 0.4], [cand[0][1], cand[0][2], Z_LINES + 0.4]]], np.float32)
            rs.append(s)
            rc.append(solid(colour, s.shape))
        self.lines["graph_ranges"].set_parts(rs, rc)
        return len(rs)

    def _draw_lost(self, st: FleetState, name: str) -> None:
        """The last 8 dropped copies of each link to or from the vehicle, sender to receiver."""
        lost: Segments = []
        lost_c: Colours = []
        for (snd, rcv), copies in st.copies.items():
            if name not in (snd, rcv):
                continue
            for cf in [c for c in copies if c.fate == "dropped"][-8:]:
                if cf.sender_en_m is not None and cf.receiver_en_m is not None:
                    s = np.array([[[*cf.sender_en_m, Z_LINES + 0.4], [*cf.receiver_en_m, Z_LINES + 0.4]]], np.float32)
                    lost.append(s)
                    lost_c.append(solid(FATE_RGB["dropped"], s.shape))
        self.lines["graph_lost"].set_parts(lost, lost_c)

    def _draw_true_track(self, v: VehicleState) -> None:
        tt = np.array(v.true_track) if len(v.true_track) >= 2 else np.zeros((0, 2))
        self.lines["graph_true"].set(polyline_segments(tt, Z_LINES + 0.35), (255, 255, 255))
