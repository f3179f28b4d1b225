"""The composed dashboard over an in-memory stand-in for viser: scene node names, the panel's ``data-*``
attributes, the odometry switch and the fault console's timed clear, with no server and no browser."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from fleet.keys import FleetKeys
from fleet.wire.messages import FaultCommand, FaultsApplied, MapImage, PoseGraph, Status
from shoreside.state import FleetState
from shoreside.ui import DashboardApp, DashboardSettings, frame_table
from shoreside.ui import scene_paths as paths
from vehicle_agent.workspace import Workspace

NAMES = ("auv1", "auv2")


class Node:
    """A scene node or GUI element: its properties, and the callbacks attached to it."""

    def __init__(self, **props: Any) -> None:
        self.__dict__.update(visible=True, **props)
        self.callbacks: list[Callable[[Any], None]] = []

    def remove(self) -> None:
        self.removed = True

    def on_click(self, cb: Callable[[Any], None]) -> Callable[[Any], None]:
        self.callbacks.append(cb)
        return cb


class Scene:
    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}

    def set_up_direction(self, direction: str) -> None:
        self.up = direction

    def _add(self, name: str, **props: Any) -> Node:
        self.nodes[name] = Node(**props)
        return self.nodes[name]

    def add_line_segments(self, name: str, points: Any, colors: Any, **kw: Any) -> Node:
        return self._add(name, points=points, colors=colors)

    def add_image(self, name: str, image: Any, render_width: float, render_height: float, **kw: Any) -> Node:
        return self._add(name, image=image, render_width=render_width, render_height=render_height)

    def add_label(self, name: str, text: str, **kw: Any) -> Node:
        return self._add(name, text=text)

    def add_mesh_simple(self, name: str, vertices: Any, faces: Any, **kw: Any) -> Node:
        return self._add(name)


class Gui:
    def __init__(self) -> None:
        self.elements: list[tuple[str, Node]] = []
        self.folders: list[str] = []

    @contextlib.contextmanager
    def add_folder(self, label: str) -> Iterator[None]:
        self.folders.append(label)
        yield

    def configure_theme(self, **kw: Any) -> None:
        pass

    def __getattr__(self, method: str) -> Callable[..., Node]:
        def add(*args: Any, **kw: Any) -> Node:
            props: dict[str, Any] = {"value": kw.get("initial_value")}
            if method == "add_dropdown":
                props["options"] = tuple(args[1])
            if method == "add_html":
                props["content"] = args[0]
            if method == "add_uplot":
                props.update(data=args[0], series=args[1])
            node = Node(**props)
            self.elements.append((args[0] if method in ("add_dropdown", "add_checkbox", "add_button") else method, node))
            return node

        return add

    def element(self, label: str) -> Node:
        return next(n for lab, n in self.elements if lab == label)


class Server:
    def __init__(self) -> None:
        self.scene, self.gui, self.initial_camera = Scene(), Gui(), Node()
        self.on_connect: list[Callable[[Any], None]] = []
        self.on_disconnect: list[Callable[[Any], None]] = []

    def on_client_connect(self, cb: Callable[[Any], None]) -> None:
        self.on_connect.append(cb)

    def on_client_disconnect(self, cb: Callable[[Any], None]) -> None:
        self.on_disconnect.append(cb)

    def stop(self) -> None:
        pass


class Client:
    """A browser whose canvas is ``w`` x ``h`` px (0 x 0 before its first camera message with a size)."""

    def __init__(self, w: int, h: int, client_id: int = 1) -> None:
        self.client_id = client_id
        self.camera = Node(image_width=w, image_height=h, client=self)
        self.camera.on_update = self.camera.on_click  # type: ignore[method-assign]

    @contextlib.contextmanager
    def atomic(self) -> Iterator[None]:
        yield


class Feed:
    def __init__(self) -> None:
        self.items: list[tuple[str, Any]] = []
        self.on_wake: Any = None

    def drain(self) -> list[tuple[str, Any]]:
        items, self.items = self.items, []
        return items

    def stats(self) -> dict[str, int]:
        return {"received_bytes": 0, "rejected": 0}

    def catch_up(self) -> int:
        return 0


def _workspaces() -> dict[str, Workspace]:
    return {
        n: Workspace.from_polygon(((e0, -60.0), (e0 + 200.0, -60.0), (e0 + 200.0, -310.0), (e0, -310.0)), 1.0)
        for n, e0 in zip(NAMES, (50.0, 250.0), strict=True)
    }


def _graph() -> PoseGraph:
    """auv1's graph: 5 own poses, 3 of auv2's poses joined by 2 odometry factors."""
    t = np.arange(5, dtype=np.float64) * 10.0
    return PoseGraph(
        vehicle="auv1", t_s=40.0, times_s=t, poses=np.stack([100.0 + t, -100.0 + 0 * t, 0 * t], axis=1),
        cov_xy_m2=np.tile(np.eye(2, dtype=np.float32), (5, 1, 1)), teammates=("auv2",) * 3,
        teammate_poses=np.array([[0.0, 300.0, -100.0, 0.0], [10.0, 310.0, -100.0, 0.0], [20.0, 320.0, -100.0, 0.0]]),
        odometry=np.array([[0.0, 10.0], [10.0, 20.0]]), odometry_teammates=("auv2", "auv2"), t_sw_s=10.0,
    )


def _app() -> tuple[DashboardApp, Server, Feed, list[FaultCommand]]:
    server, feed, sent = Server(), Feed(), []
    state = FleetState(keys=FleetKeys("t"), vehicles=NAMES, workspaces=_workspaces(), time_scale=10.0)
    app = DashboardApp(
        server=server, state=state, feed=feed, publish=sent.append, workspaces=_workspaces(),  # type: ignore[arg-type]
        frame_bytes=frame_table(), settings=DashboardSettings(title="test", catch_up=False),
    )
    app._build()
    feed.items = [
        ("telemetry", MapImage(vehicle="auv1", t_s=40.0, origin_east_m=50.0, origin_north_m=-310.0, cell_m=1.0,
                               image=np.full((250, 200), 128, np.uint8), covered_fraction=0.5)),
        ("telemetry", Status(vehicle="auv1", t_s=40.0, mode="leg", east_m=140.0, north_m=-100.0, heading_rad=0.0)),
        ("telemetry", _graph()),
    ]
    return app, server, feed, sent


def _attr(content: str, name: str) -> str:
    m = re.search(rf'{name}="([^"]*)"', content)
    assert m is not None, f"{name} not in {content[:200]}"
    return m.group(1)


def test_the_scene_and_the_panel_keep_their_names() -> None:
    app, server, _, _ = _app()
    app.step(100.0)
    nodes = server.scene.nodes
    for n in NAMES:
        assert paths.workspace_outline(n) in nodes and paths.label(n) in nodes
    assert {paths.map_image("auv1"), paths.vehicle_icon("auv1")} <= set(nodes)
    assert {paths.overlay(k) for k in ("graph_poses", "graph_ellipses", "graph_window", "graph_teammates")} <= set(nodes)
    assert server.gui.folders == ["Coverage", "Pose graph", "Acoustic traffic", "Fault console", "Events"]
    mission = next(n.content for lab, n in server.gui.elements if lab == "add_html" and "fleet-mission" in n.content)
    assert _attr(mission, "data-layer") == "estimate P(W ≥ w_th)"
    assert re.search(r'data-vehicle="auv1" data-covered="0.50000" data-map-t="40.0"', mission)


def test_hiding_the_odometry_hides_its_line_set_and_its_count() -> None:
    app, server, _, _ = _app()
    summary = next(n for lab, n in server.gui.elements if lab == "add_html" and n.content == "")
    app.step(100.0)
    odo = server.scene.nodes[paths.overlay("graph_odometry")]
    assert odo.visible and odo.points.shape == (2, 2, 3)
    assert _attr(summary.content, "data-odometry") == "2"
    assert _attr(summary.content, "data-odometry-en") == "[[300.0, -100.0, 310.0, -100.0], [310.0, -100.0, 320.0, -100.0]]"
    server.gui.element("teammates' odometry").value = False
    app.step(101.0)
    assert not odo.visible and _attr(summary.content, "data-odometry") == "0"
    server.gui.element("teammates' odometry").value = True
    app.step(102.0)
    assert odo.visible and odo.points.shape == (2, 2, 3) and _attr(summary.content, "data-odometry") == "2"


def test_a_timed_scenario_is_cleared_its_duration_after_the_emulator_applied_it() -> None:
    app, server, feed, sent = _app()
    app.step(100.0)
    for cb in server.gui.element("50 % bursty loss for 5 minutes").callbacks:
        cb(None)
    (cmd,) = sent
    app.step(100.5)
    feed.items = [("counted", FaultsApplied(request_id=cmd.request_id, ok=True, error=None, applied_at_s=40.0, active=()))]
    app.step(101.0)
    assert len(sent) == 1
    feed.items = [("telemetry", Status(vehicle="auv1", t_s=341.0, mode="leg", east_m=140.0, north_m=-100.0, heading_rad=0.0))]
    app.step(102.0)
    assert len(sent) == 2 and sent[1].action == "clear" and sent[1].request_id.startswith("timed")


def _on_screen(camera: Node, w: float, h: float) -> bool:
    """Every workspace corner projects left of the panel for a straight-down camera where this one is."""
    from shoreside.ui.camera import PANEL_WIDTH_PX
    from shoreside.view import TopView

    (e, n, height), look = camera.position, camera.look_at
    up = getattr(camera, "up_direction", None) or camera.up  # a client's camera, or the initial one
    assert (look[0], look[1]) == (e, n) and look[2] == 0.0 and up == (0.0, 1.0, 0.0)
    v = TopView(center_east_m=e, center_north_m=n, height_m=height, fov_rad=camera.fov)
    pts = [v.project(x, y, w, h) for ws in _workspaces().values() for x, y in ws.polygon]
    return all(0 < x < w - PANEL_WIDTH_PX and 0 < y < h for x, y in pts)


def test_each_browser_gets_a_camera_fitted_to_its_canvas() -> None:
    _, server, _, _ = _app()
    assert _on_screen(server.initial_camera, 1280, 960)
    for i, (w, h) in enumerate(((1600, 1000), (1024, 768), (2560, 1080))):
        client = Client(w, h, client_id=i)
        for cb in server.on_connect:
            cb(client)
        assert _on_screen(client.camera, w, h), (w, h)


def test_a_browser_without_a_canvas_size_yet_is_fitted_on_its_first_camera_message_with_one() -> None:
    _, server, _, _ = _app()
    client = Client(0, 0)
    for cb in server.on_connect:
        cb(client)
    assert not hasattr(client.camera, "position") and client.camera.callbacks
    client.camera.image_width, client.camera.image_height = 1600, 1000
    for cb in client.camera.callbacks:
        cb(client.camera)
    assert _on_screen(client.camera, 1600, 1000)
