"""The dashboard's first view frames every workspace, left of the control panel, at any aspect ratio."""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.config import load_config
from shoreside.ui.camera import INITIAL_CANVAS_PX, PANEL_WIDTH_PX, CameraFit, view_for_canvas
from shoreside.ui.drawing import scene_bounds
from shoreside.view import fit_view
from vehicle_agent.workspace import Workspace

TWO_VEHICLES = Path(__file__).resolve().parents[3] / "configs" / "two_vehicles.toml"
ASPECTS = {"16:10": 16 / 10, "4:3": 4 / 3, "16:9": 16 / 9, "5:4": 5 / 4, "21:9": 21 / 9, "1:1": 1.0}


def _workspaces() -> dict[str, Workspace]:
    cfg = load_config(TWO_VEHICLES)
    return {n: Workspace.from_polygon(v.polygon, cfg.coverage.cell_m) for n, v in cfg.vehicles.items()}


def _corners_px(ws: Workspace, w: float, h: float, bounds: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    v = view_for_canvas(bounds, w, h)
    return [v.project(e, n, w, h) for e, n in ws.polygon]


@pytest.mark.parametrize("height_px", [768, 1000, 1440])
@pytest.mark.parametrize("aspect", ASPECTS.values(), ids=ASPECTS.keys())
def test_every_workspace_corner_is_on_the_canvas_left_of_the_panel(aspect: float, height_px: int) -> None:
    wss = _workspaces()
    bounds = scene_bounds(wss)
    w, h = aspect * height_px, float(height_px)
    free_w = w - PANEL_WIDTH_PX
    xs, ys = [], []
    for ws in wss.values():
        for x, y in _corners_px(ws, w, h, bounds):
            assert 0.0 < x < free_w and 0.0 < y < h, f"{ws.bounds_m} corner at ({x:.0f}, {y:.0f}) px of {w:.0f} x {h:.0f}"
            xs.append(x)
            ys.append(y)
    # framed, not lost in the middle: the fleet spans the free width or the height to within the margin
    assert max((max(xs) - min(xs)) / free_w, (max(ys) - min(ys)) / h) > 0.85
    # and centred in the free part
    assert abs((min(xs) + max(xs)) / 2.0 - free_w / 2.0) < 1.0 and abs((min(ys) + max(ys)) / 2.0 - h / 2.0) < 1.0


def test_the_two_vehicle_fleet_fits_a_1600_by_1000_browser() -> None:
    wss = _workspaces()
    bounds = scene_bounds(wss)
    for ws in wss.values():
        for x, y in _corners_px(ws, 1600, 1000, bounds):
            assert 0 < x < 1600 - PANEL_WIDTH_PX and 0 < y < 1000


def test_the_shared_initial_view_frames_the_fleet_on_wider_canvases() -> None:
    wss = _workspaces()
    bounds = scene_bounds(wss)
    v = view_for_canvas(bounds, *INITIAL_CANVAS_PX)
    for w, h in ((1280, 960), (1600, 1000), (1920, 1080), (2560, 1440)):
        for ws in wss.values():
            for e, n in ws.polygon:
                x, y = v.project(e, n, w, h)
                assert 0 < x < w - PANEL_WIDTH_PX and 0 < y < h, (w, h, x, y)


@given(
    e0=st.floats(-5000.0, 5000.0), n0=st.floats(-5000.0, 5000.0),
    width_m=st.floats(1.0, 3000.0), height_m=st.floats(1.0, 3000.0),
    canvas_w=st.integers(640, 3840), canvas_h=st.integers(400, 2160), panel=st.integers(0, 600),
)
def test_any_area_is_framed_whenever_the_panel_leaves_a_fifth_of_the_width(
    e0: float, n0: float, width_m: float, height_m: float, canvas_w: int, canvas_h: int, panel: int
) -> None:
    if panel > 0.8 * canvas_w:
        return
    bounds = (e0, e0 + width_m, n0, n0 + height_m)
    v = fit_view(bounds, canvas_w_px=canvas_w, canvas_h_px=canvas_h, panel_w_px=panel)
    for e, n in ((bounds[0], bounds[2]), (bounds[1], bounds[3])):
        x, y = v.project(e, n, canvas_w, canvas_h)
        assert -1e-6 <= x <= canvas_w - panel + 1e-6 and -1e-6 <= y <= canvas_h + 1e-6


class _Camera:
    """A client's camera as viser's handle shows it: the canvas size of the last message, and callbacks."""

    def __init__(self, client: _Client, size_on_register: tuple[int, int] | None) -> None:
        self.client = client
        self.image_width, self.image_height = 0, 0
        self.callbacks: list[object] = []
        self._size_on_register = size_on_register
        self.fov = self.far = 0.0
        self.up_direction = self.position = self.look_at = (0.0, 0.0, 0.0)

    def on_update(self, cb: object) -> None:
        if self._size_on_register is not None:
            # The camera message with the canvas size was handled just before: no callback saw it, and a page
            # whose view does not move sends no other.
            self.image_width, self.image_height = self._size_on_register
        self.callbacks.append(cb)

    def message(self) -> None:
        """A camera message from the browser with the camera as it now is."""
        for cb in self.callbacks:
            cb(self)  # type: ignore[operator]


class _Client:
    def __init__(self, size_on_register: tuple[int, int] | None) -> None:
        self.client_id = 1
        self.camera = _Camera(self, size_on_register)

    def atomic(self) -> contextlib.nullcontext[None]:
        return contextlib.nullcontext()


_BOUNDS = (50.0, 450.0, -310.0, -60.0)  # the two-vehicle fleet's workspaces


def _connected(size_on_register: tuple[int, int] | None) -> tuple[CameraFit, _Client]:
    fit = CameraFit(_BOUNDS)
    client = _Client(size_on_register)
    fit._on_connect(client)
    return fit, client


def test_a_browser_whose_canvas_size_arrives_while_it_connects_is_still_fitted() -> None:
    _, client = _connected((1600, 900))
    want = view_for_canvas(_BOUNDS, 1600, 900)
    assert client.camera.position == want.position and client.camera.fov == want.fov_rad


def test_a_browser_fitted_on_its_first_sized_camera_message_is_fitted_once() -> None:
    _, client = _connected(None)
    assert client.camera.position == (0.0, 0.0, 0.0)  # no size yet: nothing to fit
    client.camera.image_width, client.camera.image_height = 1280, 960
    client.camera.message()
    assert client.camera.position == view_for_canvas(_BOUNDS, 1280, 960).position
    client.camera.position = (1.0, 2.0, 3.0)  # the operator moves the view: later messages leave it alone
    client.camera.message()
    assert client.camera.position == (1.0, 2.0, 3.0)


def test_a_browser_put_back_at_the_shared_initial_view_is_fitted_to_its_canvas_again() -> None:
    fit, client = _connected((1600, 900))
    camera = client.camera
    want = view_for_canvas(_BOUNDS, 1600, 900)
    assert camera.position == want.position
    assert want.position != fit.initial.position  # another canvas than the shared view's
    # viser's initial camera reaches the browser after its fit (or the operator presses "reset view").
    camera.position, camera.look_at = fit.initial.position, fit.initial.look_at
    camera.message()
    assert camera.position == want.position and camera.look_at == want.look_at
    # A view the operator chose is left alone.
    camera.position, camera.look_at = (100.0, -200.0, 300.0), (100.0, -200.0, 0.0)
    camera.message()
    assert camera.position == (100.0, -200.0, 300.0)
    camera.position, camera.look_at = fit.initial.position, fit.initial.look_at
    camera.message()
    assert camera.position == want.position
