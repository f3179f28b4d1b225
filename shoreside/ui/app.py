"""The viser adapter: draws a :class:`~shoreside.state.FleetState` in the browser and runs the fault console.

Concurrency: one render thread (``dashboard-render``) owns the state; each pass drains the feed, applies
what it got, and updates the viser scene and panel, each part at its own bounded rate (maps at most
``map_rate_hz`` per vehicle, and only when a newer map came; plots and tables a few times a second;
rings and icons at ``render_hz``). viser queues what it sends per browser and drops superseded updates
of the same node, so a slow browser costs memory bounded by the scene, never time on the Zenoh side.
GUI callbacks run on viser's threads: they publish fault commands (reliable) and push what they asked
onto the fault console's queue (a ``queue.SimpleQueue``) for the render thread to log; a browser's
connect callback fits that browser's camera to its canvas (``camera``) from the workspaces' fixed bounds.

Scene frame: viser world = the fleet's local frame, x east, y north, z up (``set_up_direction("+z")``);
headings are counter-clockwise from east, so a heading is a rotation about +z.

:class:`DashboardApp` composes the parts, each in its own module: the coverage layers
(``coverage_layers``), the vehicles and their plans (``vehicles_view``), the acoustic traffic
(``acoustic_traffic``), the pose graph (``pose_graph_view``), the plots (``time_plot``), the HTML panels
(``panels``), the fault console (``fault_console``) and the camera (``camera``), drawing with ``drawing``
and ``line_set``.
"""

from __future__ import annotations

import html
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from fleet.wire.messages import FaultCommand
from shoreside.feed import TelemetryFeed
from shoreside.state import FleetState
from shoreside.ui.acoustic_traffic import draw_traffic
from shoreside.ui.camera import CameraFit
from shoreside.ui.coverage_layers import CoverageLayers
from shoreside.ui.drawing import LAYER_P, LAYERS, VehicleColours, legend_for, scene_bounds
from shoreside.ui.fault_console import FaultConsole
from shoreside.ui.line_set import overlay_line_sets
from shoreside.ui.panels import HtmlPanel, applied_html, events_html, links_html, mission_html, vehicle_legend
from shoreside.ui.pose_graph_view import PoseGraphView
from shoreside.ui.time_plot import TimePlot
from shoreside.ui.vehicles_view import VehiclesView, add_workspaces
from vehicle_agent.workspace import Workspace

__all__ = ["DashboardApp", "DashboardSettings"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, slots=True)
class DashboardSettings:
    """How the dashboard looks and how often it redraws.

    Attributes:
        title: The mission's name, at the top of the panel.
        w_th: The coverage threshold (marked on the mean-confidence scale).
        render_hz: Render passes per wall second (rings and icons move at this rate).
        map_rate_hz: Most map images per vehicle per wall second.
        table_hz: Mission, link, fault and event tables per wall second.
        plot_hz: Plot updates per wall second.
        graph_hz: Pose-graph redraws per wall second (only when the graph changed).
        catch_up: Query the latest state when starting.
    """

    title: str = "fleet"
    w_th: float = 0.95
    render_hz: float = 10.0
    map_rate_hz: float = 1.0
    table_hz: float = 2.0
    plot_hz: float = 1.0
    graph_hz: float = 2.0
    catch_up: bool = True


class _Rate:
    """True at most ``hz`` times per second."""

    def __init__(self, hz: float) -> None:
        self.period_s = 1.0 / hz
        self.next_s = 0.0

    def due(self, wall_s: float) -> bool:
        if wall_s < self.next_s:
            return False
        self.next_s = wall_s + self.period_s
        return True


class DashboardApp:
    """The dashboard in one viser server (see the module docstring); a context manager.

    Args:
        server: The viser server (stopped by :meth:`close`).
        state: The state model (owned by the render thread from :meth:`start` on).
        feed: The subscriber side (started by the caller).
        publish: Sends a fault command to the emulator (reliable).
        workspaces: Each configured vehicle's workspace.
        frame_bytes: ``rate -> (frames, bytes per frame)`` of the modem.
        settings: Title, threshold and rates.
    """

    def __init__(
        self,
        *,
        server: Any,
        state: FleetState,
        feed: TelemetryFeed,
        publish: Callable[[FaultCommand], None],
        workspaces: Mapping[str, Workspace],
        frame_bytes: Mapping[int, tuple[int, int]],
        settings: DashboardSettings = DashboardSettings(),
    ) -> None:
        self.server = server
        self.state = state
        self.feed = feed
        self.workspaces = dict(workspaces)
        self.frame_bytes = dict(frame_bytes)
        self.settings = settings
        self._rates = {k: _Rate(hz) for k, hz in (("table", settings.table_hz), ("plot", settings.plot_hz), ("graph", settings.graph_hz))}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failure: BaseException | None = None
        self.passes = 0
        self.colours = VehicleColours()
        self.lines = overlay_line_sets(server)
        self.layers = CoverageLayers(server, settings.map_rate_hz)
        self.vehicles_view = VehiclesView(server, self.lines, self.colours)
        self.graph = PoseGraphView(self.lines, self.colours)
        self.console = FaultConsole(publish, self._wake.set)
        self._layer_shown = LAYER_P
        self.camera = CameraFit(scene_bounds(self.workspaces))

    # ------------------------------------------------------------------------------------ lifecycle

    def start(self) -> DashboardApp:
        self._build()
        self.feed.on_wake = self._wake.set
        if self.settings.catch_up:
            self.feed.catch_up()
        self._thread = threading.Thread(target=self._run, name="dashboard-render", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.server.stop()

    def __enter__(self) -> DashboardApp:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def color(self, vehicle: str) -> tuple[int, int, int]:
        """The vehicle's colour in the scene, the plots and the tables."""
        return self.colours.of(vehicle)

    # ------------------------------------------------------------------------------------ layout

    def _build(self) -> None:
        s = self.server
        s.scene.set_up_direction("+z")
        # the panel's width is what the camera sets aside for it (camera.PANEL_WIDTH_PX)
        s.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=False)
        self.camera.attach(s)
        for name in self.state.vehicles:
            self.colours.of(name)
        add_workspaces(s, self.workspaces, self.colours)
        self._build_panel()

    def _build_panel(self) -> None:
        g, st, names = self.server.gui, self.state, tuple(self.state.vehicles)
        g.add_markdown(f"### Fleet `{html.escape(self.settings.title)}`")
        self._h_mission = HtmlPanel(g.add_html("<div>waiting for the fleet...</div>"))
        self._h_legend = HtmlPanel(g.add_html(legend_for(LAYER_P, self.settings.w_th) + vehicle_legend(names, self.colours)))
        with g.add_folder("Coverage"):
            self._layer = g.add_dropdown("layer", LAYERS, initial_value=LAYER_P)
            self._show_tracks = g.add_checkbox("true tracks", initial_value=True)
            self._show_flown = g.add_checkbox("flown legs", initial_value=False)
            self._cov_plot = TimePlot(
                g, st, self.colours, attr="coverage", hold_first=False, title="covered fraction against time",
                scales={"x": {"time": False}, "y": {"auto": False, "range": (0.0, 1.0)}},
            )
        with g.add_folder("Pose graph"):
            self.graph.build(g, names)
            self._trace_plot = TimePlot(
                g, st, self.colours, attr="cov_trace", hold_first=True, title="covariance trace (m²) against time",
                scales={"x": {"time": False}},
            )
        with g.add_folder("Acoustic traffic"):
            self._h_links = HtmlPanel(g.add_html(""))
        self.console.build(g, names)
        with g.add_folder("Events"):
            self._h_events = HtmlPanel(g.add_html(""))

    # ------------------------------------------------------------------------------------ render loop

    def _run(self) -> None:
        period = 1.0 / self.settings.render_hz
        try:
            while not self._stop.is_set():
                t0 = time.monotonic()
                self.step(time.time())
                self._wake.wait(max(0.0, period - (time.monotonic() - t0)))
                self._wake.clear()
        except BaseException as exc:
            _log.exception("dashboard render thread failed")
            self.failure = exc

    def step(self, wall_s: float) -> None:
        """One pass: drain, ingest, then redraw what is due."""
        st = self.state
        self.console.drain(st)
        for kind, item in self.feed.drain():
            if kind == "alive":
                st.on_alive(*item)
                continue
            st.ingest(item, wall_s)
            self.console.on_answer(item)
        now_s = st.now_s(wall_s)
        self.console.send_due_clears(now_s)
        st.expire(wall_s)
        layer = self._layer.value
        if layer != self._layer_shown:
            self._layer_shown = layer
            self._h_legend.show(legend_for(layer, self.settings.w_th) + vehicle_legend(st.vehicles, self.colours))
            self._h_mission.show(self._mission_html(wall_s))
        maps_drawn = self._draw_scene(wall_s)
        self._draw_panel(wall_s, now_s, maps_drawn)
        self.passes += 1

    def _draw_scene(self, wall_s: float) -> int:
        """Maps, icons, tracks and traffic; the pose graph when due. The number of map images sent."""
        st = self.state
        maps_drawn = 0
        for v in list(st.vehicles.values()):
            self.colours.of(v.name)
            maps_drawn += self.layers.draw(v, self._layer_shown, wall_s)
            self.vehicles_view.draw_icon(v)
        self.vehicles_view.draw_tracks(st, show_tracks=bool(self._show_tracks.value), show_flown=bool(self._show_flown.value))
        draw_traffic(st, self.lines, self.colours, wall_s)
        if self._rates["graph"].due(wall_s):
            self.graph.draw(st)
        return maps_drawn

    def _draw_panel(self, wall_s: float, now_s: float, maps_drawn: int) -> None:
        """The tables and plots that are due."""
        st = self.state
        if maps_drawn:  # the mission table names each map's time: in the same pass as the map itself
            self._h_mission.show(self._mission_html(wall_s))
        if self._rates["table"].due(wall_s):
            self._h_mission.show(self._mission_html(wall_s))
            self._h_links.show(links_html(st, self.frame_bytes))
            self.console.applied.show(applied_html(st.faults))
            self._h_events.show(events_html(st.events))
        if self._rates["plot"].due(wall_s):
            self._cov_plot.draw(now_s)
            self._trace_plot.draw(now_s)

    def _mission_html(self, wall_s: float) -> str:
        return mission_html(
            self.state, wall_s=wall_s, layer=self._layer_shown, colours=self.colours, feed_stats=self.feed.stats()
        )
