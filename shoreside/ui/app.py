"""The viser adapter: draws a :class:`~shoreside.state.FleetState` in the browser and runs the fault console.

Concurrency: one render thread (``dashboard-render``) owns the state; each pass drains the feed, applies
what it got, and updates the viser scene and panel, each part at its own bounded rate (maps at most
``map_rate_hz`` per vehicle, and only when a newer map came; plots and tables a few times a second;
rings and icons at ``render_hz``). viser queues what it sends per browser and drops superseded updates
of the same node, so a slow browser costs memory bounded by the scene, never time on the Zenoh side.
GUI callbacks run on viser's threads: they publish fault commands (reliable) and push what they asked
onto ``_requests`` (a ``queue.SimpleQueue``) for the render thread to log.

Scene frame: viser world = the fleet's local frame, x east, y north, z up (``set_up_direction("+z")``);
headings are counter-clockwise from east, so a heading is a rotation about +z.
"""

from __future__ import annotations

import html
import itertools
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import FaultCommand, FaultsApplied, PoseGraph
from shoreside.colormap import colorize, legend_html
from shoreside.feed import TelemetryFeed
from shoreside.scenarios import (
    LOSS_MODELS,
    clear_command,
    describe_spec,
    link_choices,
    parse_link,
    scenarios,
    set_command,
)
from shoreside.state import FleetState, VehicleState
from shoreside.view import TopView, top_view
from vehicle_agent.workspace import Workspace

__all__ = ["LAYERS", "DashboardApp", "frame_table", "legend_for", "plan_parts", "scene_bounds"]

_log = logging.getLogger(__name__)

_VEHICLE_RGB: tuple[tuple[int, int, int], ...] = (
    (230, 80, 60), (60, 140, 230), (240, 170, 30), (170, 90, 220),
    (40, 190, 150), (230, 110, 180), (140, 140, 60), (90, 200, 230),
)
_FATE_RGB: dict[str, tuple[int, int, int]] = {
    "delivered": (40, 200, 80),
    "partial": (240, 170, 30),
    "range_only": (240, 210, 60),
    "dropped": (230, 40, 40),
}
_RANGE_RGB: dict[str, tuple[int, int, int]] = {
    "delivered": (40, 200, 80),  # measured here from the teammate's packet
    "acknowledged": (0, 200, 230),  # measured by the teammate from this vehicle's packet, reported back
}
Z_MAP, Z_TRUTH, Z_LINES, Z_ICONS = 0.0, 0.2, 0.5, 1.0
FUTURE_LEGS = 2  # legs drawn after the current one (the planner projects the rest at its current spacing)
LAYER_P, LAYER_MEAN, LAYER_TRUTH, LAYER_BOTH = "estimate P(W ≥ w_th)", "mean confidence", "ground truth", "both"
LAYERS: tuple[str, ...] = (LAYER_P, LAYER_MEAN, LAYER_TRUTH, LAYER_BOTH)


def _rgb(c: tuple[int, int, int]) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def scene_bounds(workspaces: Mapping[str, Workspace]) -> tuple[float, float, float, float]:
    """``(east_min, east_max, north_min, north_max)`` of every workspace, m (a default box when none)."""
    if not workspaces:
        return (-100.0, 100.0, -100.0, 100.0)
    b = np.array([ws.bounds_m for ws in workspaces.values()])
    return (float(b[:, 0].min()), float(b[:, 1].max()), float(b[:, 2].min()), float(b[:, 3].max()))


def _yaw_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0))


def _polyline_segments(pts: npt.NDArray[np.float64], z: float) -> npt.NDArray[np.float32]:
    """``(k, 2)`` points -> ``(k - 1, 2, 3)`` segments at height ``z``."""
    if len(pts) < 2:
        return np.zeros((0, 2, 3), np.float32)
    seg = np.zeros((len(pts) - 1, 2, 3), np.float32)
    seg[:, 0, :2] = pts[:-1]
    seg[:, 1, :2] = pts[1:]
    seg[:, :, 2] = z
    return seg


def _nearest_segment(wp: npt.NDArray[np.float64], p: Sequence[float]) -> int:
    """Index ``i`` of the segment ``wp[i] -> wp[i + 1]`` nearest the point ``p``."""
    a, b = wp[:-1], wp[1:]
    d = b - a
    L2 = np.maximum((d**2).sum(axis=1), 1e-9)
    t = np.clip(((np.asarray(p) - a) * d).sum(axis=1) / L2, 0.0, 1.0)
    dist = ((a + t[:, None] * d - np.asarray(p)) ** 2).sum(axis=1)
    return int(np.argmin(dist))


def _circle(e: float, n: float, r: float, z: float, k: int = 48) -> npt.NDArray[np.float32]:
    a = np.linspace(0.0, 2.0 * math.pi, k + 1)
    return _polyline_segments(np.stack([e + r * np.cos(a), n + r * np.sin(a)], axis=1), z)


def _ellipse(e: float, n: float, cov: npt.NDArray[Any], z: float, sigmas: float = 2.0, k: int = 24) -> npt.NDArray[np.float32]:
    c = np.asarray(cov, dtype=np.float64).reshape(2, 2)
    c = (c + c.T) / 2.0
    w, v = np.linalg.eigh(c)
    w = np.sqrt(np.clip(w, 0.0, None)) * sigmas
    a = np.linspace(0.0, 2.0 * math.pi, k + 1)
    pts = (v @ np.stack([w[0] * np.cos(a), w[1] * np.sin(a)])).T + np.array([e, n])
    return _polyline_segments(pts, z)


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


class _Lines:
    """One line-segments node whose content is replaced as a whole (hidden when empty)."""

    def __init__(self, server: Any, name: str, thickness: float = 2.0) -> None:
        self.server, self.name, self.thickness = server, name, thickness
        self.handle: Any = None

    def set(self, segments: npt.NDArray[np.float32], colors: npt.NDArray[np.uint8] | tuple[int, int, int]) -> None:
        if len(segments) == 0:
            if self.handle is not None:
                self.handle.visible = False
            return
        cols = np.asarray(colors, dtype=np.uint8)
        if cols.ndim == 1:
            cols = np.broadcast_to(cols, segments.shape).copy()
        if self.handle is None or self.handle.points.shape != segments.shape:
            if self.handle is not None:
                self.handle.remove()
            self.handle = self.server.scene.add_line_segments(
                self.name, segments, cols, thickness=self.thickness, thickness_units="screen"
            )
        else:
            self.handle.points = segments
            self.handle.colors = cols
            self.handle.visible = True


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
        w_th: The coverage threshold (marked on the mean-confidence scale).
        render_hz, map_rate_hz, table_hz, plot_hz: Update rates, per wall second.
        catch_up: Query the latest state when starting.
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
        title: str = "fleet",
        w_th: float = 0.95,
        render_hz: float = 10.0,
        map_rate_hz: float = 1.0,
        table_hz: float = 2.0,
        plot_hz: float = 1.0,
        catch_up: bool = True,
    ) -> None:
        self.server = server
        self.state = state
        self.feed = feed
        self._publish = publish
        self.workspaces = dict(workspaces)
        self.frame_bytes = dict(frame_bytes)
        self.title = title
        self.w_th = w_th
        self.render_hz = render_hz
        self.map_rate_hz = map_rate_hz
        self._rates = {"table": _Rate(table_hz), "plot": _Rate(plot_hz), "graph": _Rate(2.0)}
        self._catch_up = catch_up
        self._requests: queue.SimpleQueue[tuple[FaultCommand, float | None]] = queue.SimpleQueue()
        self._timed: dict[str, float] = {}  # request id -> duration, until the emulator applies it
        self._clear_at_s: list[float] = []
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failure: BaseException | None = None
        self.passes = 0
        self._map_handles: dict[str, Any] = {}
        self._truth_handles: dict[str, Any] = {}
        self._map_shown: dict[str, tuple[int, str]] = {}
        self._layer_shown = LAYER_P
        self._truth_shown: dict[str, int] = {}
        self._map_next_s: dict[str, float] = {}
        self._icons: dict[str, Any] = {}
        self._labels: dict[str, Any] = {}
        self._html_cache: dict[str, str] = {}
        self._graph_shown: tuple[str, int, bool] | None = None
        self.view: TopView = top_view(scene_bounds(self.workspaces))
        self._colors: dict[str, tuple[int, int, int]] = {}

    # ------------------------------------------------------------------------------------ lifecycle

    def start(self) -> DashboardApp:
        self._build()
        self.feed.on_wake = self._wake.set
        if self._catch_up:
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
        c = self._colors.get(vehicle)
        if c is None:
            c = self._colors[vehicle] = _VEHICLE_RGB[len(self._colors) % len(_VEHICLE_RGB)]
        return c

    # ------------------------------------------------------------------------------------ layout

    def _build(self) -> None:
        s, g = self.server, self.server.gui
        s.scene.set_up_direction("+z")
        g.configure_theme(control_width="large", show_share_button=False, dark_mode=False)
        v = self.view
        s.initial_camera.position = v.position
        s.initial_camera.look_at = v.look_at
        s.initial_camera.up = (0.0, 1.0, 0.0)
        s.initial_camera.fov = v.fov_rad
        s.initial_camera.far = v.height_m * 4.0
        for name in self.state.vehicles:
            self.color(name)
        for name, ws in self.workspaces.items():
            poly = np.array((*ws.polygon, ws.polygon[0]), dtype=np.float64)
            s.scene.add_line_segments(
                f"/workspaces/{name}", _polyline_segments(poly, Z_LINES), self.color(name),
                thickness=2.0, thickness_units="screen",
            )
            e0, _, _, n1 = ws.bounds_m
            self._labels[name] = s.scene.add_label(
                f"/labels/{name}", name, position=(e0 + 4.0, n1 + 6.0, Z_ICONS), font_screen_scale=1.2
            )
        self._lines = {
            k: _Lines(s, f"/overlay/{k}", t)
            for k, t in (
                ("true_tracks", 1.5), ("plans_flown", 1.0), ("plans_current", 3.0), ("plans_future", 1.5), ("rings", 2.0),
                ("marks", 2.5), ("graph_poses", 2.5), ("graph_ellipses", 1.2), ("graph_window", 3.0),
                ("graph_teammates", 2.0), ("graph_odometry", 2.5), ("graph_ranges", 1.5), ("graph_lost", 1.5), ("graph_true", 1.5),
                ("surfacings", 2.0),
            )
        }

        g.add_markdown(f"### Fleet `{html.escape(self.title)}`")
        self._h_mission = g.add_html("<div>waiting for the fleet...</div>")
        self._h_legend = g.add_html(legend_for(LAYER_P, self.w_th) + self._vehicle_legend())
        with g.add_folder("Coverage"):
            self._layer = g.add_dropdown("layer", LAYERS, initial_value=LAYER_P)
            self._show_tracks = g.add_checkbox("true tracks", initial_value=True)
            self._show_flown = g.add_checkbox("flown legs", initial_value=False)
            self._cov_plot = g.add_uplot(
                (np.zeros(2), *[np.zeros(2) for _ in self.state.vehicles]),
                ({"label": "mission time (s)"}, *[
                    {"label": n, "stroke": _rgb(self.color(n)), "width": 2} for n in self.state.vehicles
                ]),
                title="covered fraction against time", aspect=2.0,
                scales={"x": {"time": False}, "y": {"auto": False, "range": (0.0, 1.0)}},
            )
        with g.add_folder("Pose graph"):
            names = tuple(self.state.vehicles) or ("-",)
            self._graph_vehicle = g.add_dropdown("vehicle", names, initial_value=names[0])
            self._show_odometry = g.add_checkbox("teammates' odometry", initial_value=True)
            self._h_graph = g.add_html("")
            self._trace_plot = g.add_uplot(
                (np.zeros(2), *[np.zeros(2) for _ in self.state.vehicles]),
                ({"label": "mission time (s)"}, *[
                    {"label": n, "stroke": _rgb(self.color(n)), "width": 2} for n in self.state.vehicles
                ]),
                title="covariance trace (m²) against time", aspect=2.0, scales={"x": {"time": False}},
            )
        with g.add_folder("Acoustic traffic"):
            self._h_links = g.add_html("")
        with g.add_folder("Fault console"):
            self._h_applied = g.add_html("<div>applied: (no answer from the emulator yet)</div>")
            self._scope = g.add_dropdown("scope", link_choices(tuple(self.state.vehicles)), initial_value="all links")
            self._loss_model = g.add_dropdown("loss model", LOSS_MODELS, initial_value="bernoulli")
            self._loss_p = g.add_slider("loss probability", min=0.0, max=1.0, step=0.05, initial_value=0.5)
            self._burst = g.add_number("burst (packets)", initial_value=4.0, min=1.0, max=100.0, step=0.5)
            self._rate = g.add_dropdown("modem rate", ("keep", "0", "1", "2", "3", "4", "5"), initial_value="keep")
            self._blackout = g.add_dropdown("blackout", ("keep", "on", "off"), initial_value="keep")
            self._range = g.add_number("range limit (m, 0 keeps)", initial_value=0.0, min=0.0, max=100000.0, step=10.0)
            apply = g.add_button("Apply to scope")
            apply.on_click(lambda _: self._apply_console())
            clear = g.add_button("Clear scope")
            clear.on_click(lambda _: self._send(clear_command(parse_link(self._scope.value))))
            g.add_markdown("**Scenarios**")
            for sc in scenarios(tuple(self.state.vehicles)):
                b = g.add_button(sc.name)
                b.on_click(lambda _, sc=sc: self._send_all(sc.commands(), sc.duration_s))
        with g.add_folder("Events"):
            self._h_events = g.add_html("")

    def _vehicle_legend(self) -> str:
        items = "".join(
            f'<span style="margin-right:10px"><span style="display:inline-block;width:10px;height:10px;'
            f'background:{_rgb(self.color(n))}"></span> {html.escape(n)}</span>'
            for n in self.state.vehicles
        )
        fates = "".join(
            f'<span style="margin-right:8px;color:{_rgb(c)}">■ {f}</span>' for f, c in _FATE_RGB.items()
        )
        return f'<div style="font-size:0.8em">{items}</div><div style="font-size:0.75em">packets: {fates}</div>'

    # ------------------------------------------------------------------------------------ console

    def _apply_console(self) -> None:
        try:
            rate = None if self._rate.value == "keep" else int(self._rate.value)
            blackout = {"keep": None, "on": True, "off": False}[self._blackout.value]
            rng = float(self._range.value)
            cmd = set_command(
                link=parse_link(self._scope.value),
                loss_model=self._loss_model.value,
                loss_probability=float(self._loss_p.value),
                burst_packets=float(self._burst.value),
                rate=rate,
                blackout=blackout,
                range_limit_m=rng if rng > 0 else None,
            )
        except (ValueError, KeyError) as exc:
            _log.warning("fault console: %s", exc)
            return
        self._send(cmd)

    def _send_all(self, cmds: Sequence[FaultCommand], duration_s: float | None) -> None:
        for cmd in cmds:
            self._send(cmd, duration_s)

    def _send(self, cmd: FaultCommand, duration_s: float | None = None) -> None:
        self._requests.put((cmd, duration_s))
        self._wake.set()
        try:
            self._publish(cmd)
        except Exception as exc:  # the console must survive a transport error; the log shows it
            _log.warning("fault command %s not sent: %s", cmd.request_id, exc)

    # ------------------------------------------------------------------------------------ render loop

    def _run(self) -> None:
        period = 1.0 / self.render_hz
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
        while True:
            try:
                cmd, duration = self._requests.get_nowait()
            except queue.Empty:
                break
            st.requested(cmd)
            if duration is not None:
                self._timed[cmd.request_id] = duration
        for kind, item in self.feed.drain():
            if kind == "alive":
                st.on_alive(*item)
                continue
            st.ingest(item, wall_s)
            if isinstance(item, FaultsApplied) and item.ok and item.request_id in self._timed:
                self._clear_at_s.append(item.applied_at_s + self._timed.pop(item.request_id))
        now_s = st.now_s(wall_s)
        for t in list(self._clear_at_s):
            if now_s >= t:
                self._clear_at_s.remove(t)
                self._send(clear_command(prefix="timed"))
        st.expire(wall_s)
        layer = self._layer.value
        if layer != self._layer_shown:
            self._layer_shown = layer
            self._html("legend", self._h_legend, legend_for(layer, self.w_th) + self._vehicle_legend())
            self._html("mission", self._h_mission, self._mission_html(wall_s))
        maps_drawn = 0
        for v in list(st.vehicles.values()):
            self.color(v.name)
            maps_drawn += self._draw_maps(v, wall_s)
            self._draw_icon(v)
        self._draw_tracks()
        self._draw_traffic(wall_s)
        if self._rates["graph"].due(wall_s):
            self._draw_graph()
        if maps_drawn:  # the mission table names each map's time: in the same pass as the map itself
            self._html("mission", self._h_mission, self._mission_html(wall_s))
        if self._rates["table"].due(wall_s):
            self._html("mission", self._h_mission, self._mission_html(wall_s))
            self._html("links", self._h_links, self._links_html())
            self._html("applied", self._h_applied, self._applied_html())
            self._html("events", self._h_events, self._events_html())
        if self._rates["plot"].due(wall_s):
            self._draw_plots(now_s)
        self.passes += 1

    def _html(self, key: str, handle: Any, content: str) -> None:
        if self._html_cache.get(key) != content:
            self._html_cache[key] = content
            handle.content = content

    # ------------------------------------------------------------------------------------ maps

    def _draw_maps(self, v: VehicleState, wall_s: float) -> int:
        """Draw the vehicle's newest map and truth layer when due; the number of map images sent."""
        sent = 0
        layer = self._layer_shown
        show_est = layer != LAYER_TRUTH
        show_truth = layer in (LAYER_TRUTH, LAYER_BOTH)
        kind = LAYER_MEAN if layer == LAYER_MEAN else LAYER_P
        m = v.map
        if m is not None and m.image.size:
            ver = (v.versions["map"], kind)
            h = self._map_handles.get(v.name)
            shown = self._map_shown.get(v.name)
            # a newer map at most at map_rate_hz; a switch of layer at once
            if shown != ver and (
                (shown is not None and shown[1] != kind) or wall_s >= self._map_next_s.get(v.name, 0.0)
            ):
                self._map_next_s[v.name] = wall_s + 1.0 / self.map_rate_hz
                self._map_shown[v.name] = ver
                # an older sender has no mean-confidence image: its P(W >= w_th) stays
                img = m.mean_image if kind == LAYER_MEAN and m.mean_image.shape == m.image.shape else m.image
                rgba = colorize(img)
                rows, cols = m.image.shape
                w, hgt = cols * m.cell_m, rows * m.cell_m
                pos = (m.origin_east_m + w / 2.0, m.origin_north_m + hgt / 2.0, Z_MAP)
                if h is None or h.render_width != w or h.render_height != hgt:
                    if h is not None:
                        h.remove()
                    h = self.server.scene.add_image(
                        f"/maps/{v.name}", rgba, w, hgt, format="png", position=pos, cast_shadow=False,
                        receive_shadow=False,
                    )
                    self._map_handles[v.name] = h
                else:
                    h.image = rgba
                sent += 1
            if h is not None and h.visible != show_est:
                h.visible = show_est
        tm = v.truth_map
        if tm is not None and v.workspace is not None:
            truth_ver = v.versions["truth_map"]
            h = self._truth_handles.get(v.name)
            if show_truth and (h is None or self._truth_shown.get(v.name) != truth_ver) and wall_s >= self._map_next_s.get("truth/" + v.name, 0.0):
                self._map_next_s["truth/" + v.name] = wall_s + 1.0 / self.map_rate_hz
                self._truth_shown[v.name] = truth_ver
                # truth confidence in [0.5, 1] -> covered (>= w_th) drawn as 1, else scaled below the threshold
                conf = tm.confidence.T  # (ny, nx): rows north, row 0 south
                scaled = np.where(conf >= tm.w_th - 1e-6, 1.0, np.clip((conf - 0.5) / (tm.w_th - 0.5), 0.0, 1.0) * 0.45)
                rgba = colorize(np.asarray(np.round(scaled * 255), dtype=np.uint8), alpha=200)
                e0, e1, n0, n1 = v.workspace.bounds_m
                if h is None:
                    h = self.server.scene.add_image(
                        f"/truth/{v.name}", rgba, e1 - e0, n1 - n0, format="png",
                        position=((e0 + e1) / 2.0, (n0 + n1) / 2.0, Z_TRUTH), cast_shadow=False, receive_shadow=False,
                    )
                    self._truth_handles[v.name] = h
                else:
                    h.image = rgba
            if h is not None and h.visible != show_truth:
                h.visible = show_truth
        return sent

    # ------------------------------------------------------------------------------------ vehicles

    def _draw_icon(self, v: VehicleState) -> None:
        pose = v.estimate() or v.position()
        if pose is None:
            return
        e, n, yaw = pose
        icon = self._icons.get(v.name)
        if icon is None:
            verts = np.array([[9.0, 0.0, 0.0], [-6.0, 5.0, 0.0], [-6.0, -5.0, 0.0]], dtype=np.float32)
            icon = self.server.scene.add_mesh_simple(
                f"/vehicles/{v.name}", verts, np.array([[0, 1, 2]], dtype=np.uint32), color=self.color(v.name),
                side="double", cast_shadow=False, receive_shadow=False, flat_shading=True,
            )
            self._icons[v.name] = icon
        icon.position = (e, n, Z_ICONS)
        icon.wxyz = _yaw_wxyz(yaw)

    def _draw_tracks(self) -> None:
        st = self.state
        segs, cols = [], []
        if self._show_tracks.value:
            for v in st.vehicles.values():
                if len(v.true_track) >= 2:
                    s = _polyline_segments(np.array(v.true_track), Z_LINES)
                    segs.append(s)
                    cols.append(np.broadcast_to(np.array((235, 235, 235), np.uint8), s.shape))
        self._set("true_tracks", segs, cols)
        flown, cur, fut, surf = [], [], [], []
        for v in st.vehicles.values():
            p = v.plan
            c = np.array(self.color(v.name), np.uint8)
            if p is not None and len(p.waypoints) >= 2:
                wp = np.asarray(p.waypoints, dtype=np.float64)
                est = v.estimate()
                if len(p.leg_starts):
                    done = v.status is not None and v.status.done
                    f, now, later = plan_parts(wp, np.asarray(p.leg_starts), p.track_index, done)
                    if self._show_flown.value:
                        flown += [(_polyline_segments(leg, Z_LINES), (c * 0.3 + 60).astype(np.uint8)) for leg in f]
                    later = later[:FUTURE_LEGS]
                    if now and est is not None:  # the current leg from where the vehicle is to its end
                        leg = now[0]
                        i = _nearest_segment(leg, est[:2]) if len(leg) >= 2 else 0
                        now = [np.vstack([[est[0], est[1]], leg[i + 1 :]])]
                    cur += [(_polyline_segments(leg, Z_LINES + 0.1), c) for leg in now]
                    fut += [(_polyline_segments(leg, Z_LINES), (c * 0.55).astype(np.uint8)) for leg in later]
                else:  # an older sender: one polyline; current is the segment the vehicle is nearest and the next
                    i = _nearest_segment(wp, est[:2]) if est is not None else 0
                    head = wp[i + 1 : i + 3]
                    if est is not None:
                        head = np.vstack([[est[0], est[1]], head])
                    cur.append((_polyline_segments(head, Z_LINES + 0.1), c))
                    fut.append((_polyline_segments(wp[min(i + 2, len(wp) - 1) :], Z_LINES), (c * 0.55).astype(np.uint8)))
            for _, e, n in v.surfacings[-30:]:
                surf.append((_circle(e, n, 6.0, Z_ICONS, 12), np.array((255, 255, 255), np.uint8)))
        for key, parts in (("plans_flown", flown), ("plans_current", cur), ("plans_future", fut), ("surfacings", surf)):
            parts = [(seg, col) for seg, col in parts if len(seg)]
            self._set(key, [seg for seg, _ in parts], [np.broadcast_to(col, seg.shape) for seg, col in parts])

    def _set(self, key: str, segs: Sequence[npt.NDArray[np.float32]], cols: Sequence[npt.NDArray[np.uint8]]) -> None:
        if segs:
            self._lines[key].set(np.concatenate(segs), np.concatenate(cols))
        else:
            self._lines[key].set(np.zeros((0, 2, 3), np.float32), (0, 0, 0))

    # ------------------------------------------------------------------------------------ acoustics

    def _draw_traffic(self, wall_s: float) -> None:
        st = self.state
        segs, cols = [], []
        for ring in st.rings:
            r = st.ring_radius_m(ring, wall_s)
            if r <= 0.0 or r > ring.max_radius_m:
                continue
            s = _circle(ring.origin_east_m, ring.origin_north_m, r, Z_LINES + 0.2)
            fade = 1.0 - 0.6 * r / ring.max_radius_m
            segs.append(s)
            cols.append(np.broadcast_to((np.array(self.color(ring.sender)) * fade).astype(np.uint8), s.shape))
        self._set("rings", segs, cols)
        segs, cols = [], []
        for m in st.marks:
            c = np.array(_FATE_RGB.get(m.fate, (200, 200, 200)), np.uint8)
            if m.fate == "dropped":
                d = 7.0
                s = np.array(
                    [[[m.east_m - d, m.north_m - d, Z_ICONS], [m.east_m + d, m.north_m + d, Z_ICONS]],
                     [[m.east_m - d, m.north_m + d, Z_ICONS], [m.east_m + d, m.north_m - d, Z_ICONS]]],
                    np.float32,
                )
            else:
                s = _circle(m.east_m, m.north_m, 9.0, Z_ICONS, 16)
            segs.append(s)
            cols.append(np.broadcast_to(c, s.shape))
        self._set("marks", segs, cols)

    # ------------------------------------------------------------------------------------ pose graph

    def _draw_graph(self) -> None:
        st = self.state
        names = tuple(st.vehicles)
        if names and tuple(self._graph_vehicle.options) != names:
            current = self._graph_vehicle.value
            self._graph_vehicle.options = names
            if current in names:
                self._graph_vehicle.value = current
        name = self._graph_vehicle.value
        v = st.vehicles.get(name)
        if v is None or v.graph is None:
            return
        show_odo = bool(self._show_odometry.value)
        key = (name, v.versions["graph"] + 1000003 * v.versions["truth"] // 10, show_odo)
        if self._graph_shown == key:
            return
        self._graph_shown = key
        g: PoseGraph = v.graph
        c = np.array(self.color(name), np.uint8)
        poses = np.asarray(g.poses, dtype=np.float64)
        self._lines["graph_poses"].set(_polyline_segments(poses[:, :2], Z_LINES + 0.3), c)
        ell = []
        if len(poses):
            idx = np.unique(np.linspace(0, len(poses) - 1, min(len(poses), 30)).astype(int))
            ell = [_ellipse(poses[i, 0], poses[i, 1], g.cov_xy_m2[i], Z_LINES + 0.3) for i in idx]
        self._set("graph_ellipses", ell, [np.broadcast_to(np.array((255, 255, 255), np.uint8), s.shape) for s in ell])
        win = []
        times = np.asarray(g.times_s, dtype=np.float64)
        if len(times):
            i = int(np.clip(np.searchsorted(times, g.t_sw_s), 0, len(times) - 1))
            win = [_circle(poses[i, 0], poses[i, 1], 8.0, Z_ICONS, 4)]
        self._set("graph_window", win, [np.broadcast_to(np.array((255, 255, 0), np.uint8), s.shape) for s in win])
        tm, tm_c, odo, odo_c = [], [], [], []
        tp = np.asarray(g.teammate_poses, dtype=np.float64)
        at = {(mate, float(r[0])): (float(r[1]), float(r[2])) for mate, r in zip(g.teammates, tp, strict=False)}
        for mate in sorted(set(g.teammates)):
            rows = tp[[i for i, t in enumerate(g.teammates) if t == mate]]
            col = np.array(self.color(mate), np.uint8)
            if len(rows):
                crosses = np.concatenate([_circle(r[1], r[2], 1.5, Z_LINES + 0.3, 6) for r in rows])
                if not len(g.odometry_teammates):  # an older sender: the poses joined in time order
                    s = _polyline_segments(rows[np.argsort(rows[:, 0])][:, 1:3], Z_LINES + 0.3)
                    crosses = np.concatenate([s, crosses]) if len(s) else crosses
                tm.append(crosses)
                tm_c.append(np.broadcast_to(col, crosses.shape))
        for mate, (t_a, t_b) in zip(g.odometry_teammates, np.asarray(g.odometry, dtype=np.float64), strict=False):
            a, b = at.get((mate, float(t_a))), at.get((mate, float(t_b)))
            if a is None or b is None or not show_odo:
                continue
            seg = np.array([[[a[0], a[1], Z_LINES + 0.35], [b[0], b[1], Z_LINES + 0.35]]], np.float32)
            odo.append(seg)
            odo_c.append(np.broadcast_to(np.array(self.color(mate), np.uint8), seg.shape))
        self._set("graph_teammates", tm, tm_c)
        self._set("graph_odometry", odo, odo_c)
        rs, rc = [], []
        rng = np.asarray(g.ranges, dtype=np.float64)
        fates = g.range_fates if len(g.range_fates) == len(rng) else None
        for k, (row, mate) in enumerate(zip(rng, g.range_teammates, strict=False)):
            own_t, mate_t = float(row[0]), float(row[1])
            # a factor of the graph as it is: its own pose in the window, the teammate's pose still there
            if not len(times) or not times[0] - 0.5 <= own_t <= times[-1] + 0.5:
                continue
            cand = [r for r, t in zip(tp, g.teammates, strict=False) if t == mate and abs(r[0] - mate_t) <= 0.5]
            if not cand:
                continue
            own = [float(np.interp(own_t, times, poses[:, 0])), float(np.interp(own_t, times, poses[:, 1]))]
            best = cand[0]
            if fates is not None:
                colour = _RANGE_RGB[fates[k]]
            else:  # an older sender: the fate of the teammate's packet, as the emulator reported it
                colour = _FATE_RGB.get(st.copy_fate(mate, name, mate_t) or "delivered", (200, 200, 200))
            s = np.array([[[own[0], own[1], Z_LINES + 0.4], [best[1], best[2], Z_LINES + 0.4]]], np.float32)
            rs.append(s)
            rc.append(np.broadcast_to(np.array(colour, np.uint8), s.shape))
        self._set("graph_ranges", rs, rc)
        lost, lost_c = [], []
        for (snd, rcv), copies in st.copies.items():
            if name not in (snd, rcv):
                continue
            for cf in [c for c in copies if c.fate == "dropped"][-8:]:
                if cf.fate == "dropped" and cf.sender_en_m is not None and cf.receiver_en_m is not None:
                    s = np.array([[[*cf.sender_en_m, Z_LINES + 0.4], [*cf.receiver_en_m, Z_LINES + 0.4]]], np.float32)
                    lost.append(s)
                    lost_c.append(np.broadcast_to(np.array(_FATE_RGB["dropped"], np.uint8), s.shape))
        self._set("graph_lost", lost, lost_c)
        tt = np.array(v.true_track) if len(v.true_track) >= 2 else np.zeros((0, 2))
        self._lines["graph_true"].set(_polyline_segments(tt, Z_LINES + 0.35), (255, 255, 255))
        trace = float(np.trace(g.cov_xy_m2[-1])) if len(g.cov_xy_m2) else float("nan")
        n_ack = sum(f == "acknowledged" for f in g.range_fates)
        n_drawn = len(rs)
        odo_json = html.escape(json.dumps([[round(float(x), 2) for x in seg[:, :2].ravel()] for seg in (o[0] for o in odo)]))
        self._html(
            "graph", self._h_graph,
            f'<div class="fleet-graph" style="font-size:0.8em" data-vehicle="{html.escape(name)}" '
            f'data-teammate-poses="{len(tp)}" data-odometry="{len(odo)}" data-odometry-en="{odo_json}" '
            f'data-ranges="{len(rng)}" data-ranges-drawn="{n_drawn}" data-acknowledged="{n_ack}">'
            f"{html.escape(name)}: {len(poses)} poses in the window from t_sw = {g.t_sw_s:.0f} s (yellow square), "
            f"2σ ellipses (white); {len(tp)} teammate poses joined by {len(odo)} odometry factors received "
            f"(teammate's colour); {len(rng)} ranges, {n_drawn} of them between poses still in the graph: "
            f'<span style="color:{_rgb(_RANGE_RGB["delivered"])}">■</span> from the teammate\'s packet '
            f'{len(rng) - n_ack}, <span style="color:{_rgb(_RANGE_RGB["acknowledged"])}">■</span> from this '
            f"vehicle's, reported back {n_ack}; red: packets lost; newest trace {trace:.1f} m²</div>",
        )

    # ------------------------------------------------------------------------------------ panels

    def _draw_plots(self, now_s: float) -> None:
        st = self.state
        names = list(st.vehicles)
        t_end = max(now_s, 1.0)
        grid = np.linspace(0.0, t_end, 200)
        for handle, attr in ((self._cov_plot, "coverage"), (self._trace_plot, "cov_trace")):
            series = []
            for n in names:
                h = getattr(st.vehicles[n], attr)
                if len(h):
                    series.append(np.interp(grid, h.t_s, h.values, left=h.values[0] if attr == "cov_trace" else 0.0))
                else:
                    series.append(np.zeros_like(grid))
            if len(series) + 1 != len(handle.data):
                handle.series = ({"label": "mission time (s)"}, *[
                    {"label": n, "stroke": _rgb(self.color(n)), "width": 2} for n in names
                ])
            handle.data = (grid, *series)

    def _mission_html(self, wall_s: float) -> str:
        st = self.state
        rows = []
        for n, v in st.vehicles.items():
            s = v.status
            alive = "●" if v.alive else "○"
            alive_c = "#2a2" if v.alive else "#c33"
            frac = v.map.covered_fraction if v.map is not None else (s.covered_fraction if s else 0.0)
            map_t = f"{v.map.t_s:.1f}" if v.map is not None else "-"
            truth = f"{v.truth_map.fraction_covered():.3f}" if v.truth_map is not None and v.truth is not None else "-"
            mode = html.escape(s.mode) if s is not None else "-"
            path = f"{s.path_length_m:.0f} m" if s is not None else "-"
            rows.append(
                f'<tr data-vehicle="{html.escape(n)}" data-covered="{frac:.5f}" data-map-t="{map_t}">'
                f'<td style="color:{_rgb(self.color(n))}"><b>{html.escape(n)}</b></td>'
                f'<td style="color:{alive_c}">{alive}</td><td>{mode}</td>'
                f"<td>{100 * frac:.1f} %</td><td>{truth}</td><td>{path}</td></tr>"
            )
        emu = ", ".join(sorted(st.alive.get("emulator", ()))) or "none"
        sim = ", ".join(sorted(st.alive.get("sim", ()))) or "none"
        now = st.now_s(wall_s)
        done = ""
        if st.summary is not None:
            done = '<div style="color:#2a2"><b>Mission complete</b>: ' + ", ".join(
                f"{html.escape(n)} {d['covered_fraction']:.3f} covered in {d['duration_s']:.0f} s"
                for n, d in st.summary["vehicles"].items() if d["covered_fraction"] is not None
            ) + "</div>"
        fs = self.feed.stats()
        return (
            f'<div style="font-size:0.85em" class="fleet-mission" data-mission-t="{now:.1f}" '
            f'data-layer="{html.escape(self._layer_shown)}" data-transient="{len(st.rings) + len(st.marks)}">'
            f"<div>mission time <b>{now:,.0f} s</b> · time scale ×{st.time_scale:g} · emulator: {emu} · sim: {sim}</div>"
            '<table style="width:100%;border-collapse:collapse"><tr><th align=left>vehicle</th><th>alive</th>'
            "<th>mode</th><th>covered</th><th>truth</th><th>path</th></tr>"
            + "".join(rows)
            + f"</table>{done}<div style='color:#888;font-size:0.85em'>received {fs['received_bytes'] / 1e6:.1f} MB, "
            f"rejected {fs['rejected']}, queue drops {fs.get('counted_queue_full', 0)}</div></div>"
        )

    def _links_html(self) -> str:
        st = self.state
        rows = []
        for (a, b), link in sorted(st.links.items()):
            reasons = ", ".join(f"{k} {n}" for k, n in link.drop_reasons.most_common(3))
            rows.append(
                f'<tr class="fleet-link" data-link="{html.escape(a)}>{html.escape(b)}" '
                f'data-delivered="{link.delivered}" data-dropped="{link.dropped}">'
                f"<td>{html.escape(a)} → {html.escape(b)}</td><td>{link.delivered}</td>"
                f"<td>{link.fates['partial'] + link.fates['range_only']}</td><td>{link.dropped}</td>"
                f'<td style="font-size:0.85em">{html.escape(reasons)}</td></tr>'
            )
        size_rows = []
        for sender, s in sorted(st.senders.items()):
            frames, fb = self.frame_bytes.get(s.rate, (0, 0))
            cap = frames * fb
            mean = s.bytes_total / s.accepted if s.accepted else 0.0
            pct = 100.0 * mean / cap if cap else 0.0
            size_rows.append(
                f"<tr><td>{html.escape(sender)}</td><td>{s.accepted}</td><td>{mean:.0f} / {s.max_bytes} B</td>"
                f"<td>{frames} × {fb} B (rate {s.rate})</td>"
                f'<td><div style="width:60px;height:8px;border:1px solid #888">'
                f'<div style="width:{min(pct, 100):.0f}%;height:100%;background:#3a7"></div></div></td></tr>'
            )
        return (
            '<div style="font-size:0.8em"><table style="width:100%"><tr><th align=left>link</th><th>delivered</th>'
            "<th>partial / range</th><th>dropped</th><th align=left>reasons</th></tr>"
            + ("".join(rows) or "<tr><td colspan=5>no packets yet</td></tr>")
            + "</table><div style='margin-top:4px'><b>bytes per packet against the frame size</b></div>"
            '<table style="width:100%"><tr><th align=left>sender</th><th>sent</th><th>mean / max</th>'
            "<th>frames</th><th>fill</th></tr>" + "".join(size_rows) + "</table></div>"
        )

    def _applied_html(self) -> str:
        f = self.state.faults
        if f is None:
            return '<div class="fleet-faults-applied" data-active="">applied: (no answer from the emulator yet)</div>'
        active = [describe_spec(s) for s in f.active]
        body = "<br>".join(html.escape(a) for a in active) or "no faults: the configured channel"
        err = "" if f.ok else f'<div style="color:#c33">last request refused: {html.escape(f.error or "")}</div>'
        return (
            f'<div class="fleet-faults-applied" data-active="{html.escape(" | ".join(active))}" '
            f'data-request="{html.escape(f.request_id)}" style="font-size:0.85em">'
            f"<b>applied by the emulator</b> (at {f.applied_at_s:.0f} s):<br>{body}{err}</div>"
        )

    def _events_html(self) -> str:
        lines = [f"{t:8.1f} s  {html.escape(text)}" for t, text in list(self.state.events)[-60:]][::-1]
        return (
            '<pre class="fleet-events" style="font-size:0.72em;max-height:260px;overflow:auto;margin:0">'
            + "\n".join(lines)
            + "</pre>"
        )


def frame_table() -> dict[int, tuple[int, int]]:
    """``rate -> (frames, bytes per frame)`` of the WHOI Micro-Modem rates."""
    from fleet.modem import MODEM_RATES

    return {r.rate: (r.frames, r.frame_bytes) for r in MODEM_RATES}

