"""The dashboard's camera: a top view that frames every workspace, fitted to each browser's canvas.

viser sends one initial camera to every browser before it knows the browser's canvas. Each browser
reports its canvas size with its first camera message; its connect callback (on viser's threads) then
fits that browser's camera to its canvas, setting aside the part the floating control panel covers, so
the first view frames every workspace whatever the canvas's aspect ratio. A browser whose camera later
shows the shared initial view again (viser replays the initial camera to a browser that connects, which
may come after the fit; or the operator pressed "reset view") is fitted to its canvas again. The
callbacks read only the fixed bounds and a set of the browsers fitted (under its lock); they touch no
state of the render thread.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Final

from shoreside.view import TopView, fit_view

__all__ = ["INITIAL_CANVAS_PX", "PANEL_WIDTH_PX", "CameraFit", "view_for_canvas"]

_log = logging.getLogger(__name__)

PANEL_WIDTH_PX: Final = 24 * 16 + 2 * 15
"""What the floating control panel covers at the right of the canvas, px: ``control_width="large"`` is
24 em of 16 px, with viser's 15 px gap on either side (viser 1.1.1 client: ``controlWidth.ts``,
``dock/types.ts``). viser reports the canvas in device pixels: on a screen with a device pixel ratio above
1 the panel covers more of it than this, and the fleet is framed a little under the panel's edge."""

INITIAL_CANVAS_PX: Final = (1280, 960)
"""The canvas the view shared by every browser is fitted to (before its own fit, and on "reset view"):
a small desktop window, 4:3."""


def view_for_canvas(bounds_m: tuple[float, float, float, float], width_px: float, height_px: float) -> TopView:
    """The top view that frames ``(east_min, east_max, north_min, north_max)`` on a canvas of that size,
    left of the control panel."""
    return fit_view(bounds_m, canvas_w_px=width_px, canvas_h_px=height_px, panel_w_px=PANEL_WIDTH_PX)


class CameraFit:
    """Sets the initial camera, then fits each browser's camera once to its own canvas.

    Args:
        bounds_m: ``(east_min, east_max, north_min, north_max)`` to frame, m.
    """

    def __init__(self, bounds_m: tuple[float, float, float, float]) -> None:
        self.bounds_m = bounds_m
        self.initial = view_for_canvas(bounds_m, *INITIAL_CANVAS_PX)
        self._lock = threading.Lock()  # guards _fitted: connect and camera callbacks run on viser's threads
        self._fitted: set[int] = set()

    def attach(self, server: Any) -> None:
        """Set the server's initial camera and fit every browser that connects."""
        v, cam = self.initial, server.initial_camera
        cam.position = v.position
        cam.look_at = v.look_at
        cam.up = (0.0, 1.0, 0.0)  # north at the top of the screen
        cam.fov = v.fov_rad
        cam.far = v.height_m * 4.0
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def _on_disconnect(self, client: Any) -> None:
        with self._lock:
            self._fitted.discard(client.client_id)

    def _on_connect(self, client: Any) -> None:
        # Every camera message: the first with a canvas size fits the view, and one that shows the shared
        # initial view again fits it again (below). The message with the size may be handled between
        # a try before the callback's registration and the registration (viser runs this callback on a
        # thread of its own), and a browser whose view does not move sends no other: so try after it.
        client.camera.on_update(lambda camera: self._on_camera(camera.client))
        self.fit(client)

    def _on_camera(self, client: Any) -> None:
        if not self.fit(client) or not self._at_initial(client.camera):
            return
        # Back at the view shared by every browser, on a canvas it was not fitted to: viser's initial
        # camera arrived after this browser's fit (it replays it to a browser that connects), or the
        # operator pressed "reset view". Either way the fleet is framed for this canvas again.
        w, h = client.camera.image_width, client.camera.image_height
        v = view_for_canvas(self.bounds_m, w, h)
        if not _same_view(v, self.initial):
            self._apply(client, v)
            _log.debug("camera of client %s back at the initial view: fitted again", client.client_id)

    def _at_initial(self, camera: Any) -> bool:
        v = self.initial
        tol = 1e-3 * v.height_m
        return _close(camera.position, v.position, tol) and _close(camera.look_at, v.look_at, tol)

    def fit(self, client: Any) -> bool:
        """Fit the client's camera to its canvas, once; False while it has reported no canvas size."""
        w, h = client.camera.image_width, client.camera.image_height
        if w <= 0 or h <= 0:
            return False
        with self._lock:
            if client.client_id in self._fitted:
                return True
            self._fitted.add(client.client_id)
        self._apply(client, view_for_canvas(self.bounds_m, w, h))
        _log.debug("camera of client %s fitted to %d x %d px", client.client_id, w, h)
        return True

    def _apply(self, client: Any, v: TopView) -> None:
        with client.atomic():
            camera = client.camera
            camera.fov = v.fov_rad
            camera.far = v.height_m * 4.0
            camera.up_direction = (0.0, 1.0, 0.0)
            camera.position = v.position  # moves the look-at point with it: set the look-at after
            camera.look_at = v.look_at


def _close(a: Any, b: Any, tol: float) -> bool:
    return all(abs(float(x) - float(y)) <= tol for x, y in zip(a, b, strict=True))


def _same_view(a: TopView, b: TopView) -> bool:
    tol = 1e-6 * max(a.height_m, b.height_m)
    return _close(a.position, b.position, tol) and _close(a.look_at, b.look_at, tol) and abs(a.fov_rad - b.fov_rad) < 1e-9
