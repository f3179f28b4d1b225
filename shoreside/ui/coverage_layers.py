"""The coverage layers in the scene: each vehicle's map image and its ground-truth image.

A map image is drawn flat at ``Z_MAP`` over the area it covers, the truth at ``Z_TRUTH`` over the workspace;
the layer chosen in the panel decides which are visible. A newer image of a vehicle goes at most
``map_rate_hz`` times a wall second; a switch of layer goes at once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import MapImage
from shoreside.colormap import colorize
from shoreside.state import VehicleState
from shoreside.ui import scene_paths
from shoreside.ui.drawing import LAYER_BOTH, LAYER_MEAN, LAYER_P, LAYER_TRUTH, Z_MAP, Z_TRUTH
from vehicle_agent.truth_coverage import TruthCoverage

__all__ = ["CoverageLayers", "map_rgba", "truth_rgba"]


def map_rgba(m: MapImage, kind: str) -> npt.NDArray[np.uint8]:
    """``(rows, cols, 4)`` RGBA of the map's P(W ≥ w_th) image, or of its mean confidence (``LAYER_MEAN``)."""
    # an older sender has no mean-confidence image: its P(W >= w_th) stays
    img = m.mean_image if kind == LAYER_MEAN and m.mean_image.shape == m.image.shape else m.image
    return colorize(img)


def truth_rgba(tm: TruthCoverage) -> npt.NDArray[np.uint8]:
    """``(ny, nx, 4)`` RGBA of the truth: covered (≥ w_th) at the top of the scale, else scaled below it."""
    conf = tm.confidence.T  # (ny, nx): rows north, row 0 south
    scaled = np.where(conf >= tm.w_th - 1e-6, 1.0, np.clip((conf - 0.5) / (tm.w_th - 0.5), 0.0, 1.0) * 0.45)
    return colorize(np.asarray(np.round(scaled * 255), dtype=np.uint8), alpha=200)


class CoverageLayers:
    """Every vehicle's map and truth images (see the module docstring); used by the render thread only.

    Args:
        server: The viser server.
        map_rate_hz: Most images of one vehicle per wall second.
    """

    def __init__(self, server: Any, map_rate_hz: float) -> None:
        self.server = server
        self.map_rate_hz = map_rate_hz
        self._maps: dict[str, Any] = {}
        self._truths: dict[str, Any] = {}
        self._map_shown: dict[str, tuple[int, str]] = {}  # vehicle -> (map version, kind) drawn
        self._truth_shown: dict[str, int] = {}
        self._next_s: dict[str, float] = {}  # vehicle (or "truth/" + vehicle) -> earliest wall s of the next image

    def draw(self, v: VehicleState, layer: str, wall_s: float) -> int:
        """Draw the vehicle's newest map and truth for ``layer`` when due; the number of map images sent."""
        sent = self._draw_map(v, layer, wall_s)
        self._draw_truth(v, layer in (LAYER_TRUTH, LAYER_BOTH), wall_s)
        return sent

    def _draw_map(self, v: VehicleState, layer: str, wall_s: float) -> int:
        m = v.map
        if m is None or not m.image.size:
            return 0
        show = layer != LAYER_TRUTH
        kind = LAYER_MEAN if layer == LAYER_MEAN else LAYER_P
        ver = (v.versions["map"], kind)
        h = self._maps.get(v.name)
        shown = self._map_shown.get(v.name)
        sent = 0
        # a newer map at most at map_rate_hz; a switch of layer at once
        if shown != ver and ((shown is not None and shown[1] != kind) or wall_s >= self._next_s.get(v.name, 0.0)):
            self._next_s[v.name] = wall_s + 1.0 / self.map_rate_hz
            self._map_shown[v.name] = ver
            h = self._send_map(v.name, m, map_rgba(m, kind), h)
            sent = 1
        if h is not None and h.visible != show:
            h.visible = show
        return sent

    def _send_map(self, name: str, m: MapImage, rgba: npt.NDArray[np.uint8], h: Any) -> Any:
        rows, cols = m.image.shape
        w, hgt = cols * m.cell_m, rows * m.cell_m
        pos = (m.origin_east_m + w / 2.0, m.origin_north_m + hgt / 2.0, Z_MAP)
        if h is None or h.render_width != w or h.render_height != hgt:
            if h is not None:
                h.remove()
            h = self.server.scene.add_image(
                scene_paths.map_image(name), rgba, w, hgt, format="png", position=pos, cast_shadow=False,
                receive_shadow=False,
            )
            self._maps[name] = h
        else:
            h.image = rgba
        return h

    def _draw_truth(self, v: VehicleState, show: bool, wall_s: float) -> None:
        tm = v.truth_map
        if tm is None or v.workspace is None:
            return
        key = "truth/" + v.name
        ver = v.versions["truth_map"]
        h = self._truths.get(v.name)
        if show and (h is None or self._truth_shown.get(v.name) != ver) and wall_s >= self._next_s.get(key, 0.0):
            self._next_s[key] = wall_s + 1.0 / self.map_rate_hz
            self._truth_shown[v.name] = ver
            rgba = truth_rgba(tm)
            if h is None:
                e0, e1, n0, n1 = v.workspace.bounds_m
                h = self.server.scene.add_image(
                    scene_paths.truth_image(v.name), rgba, e1 - e0, n1 - n0, format="png",
                    position=((e0 + e1) / 2.0, (n0 + n1) / 2.0, Z_TRUTH), cast_shadow=False, receive_shadow=False,
                )
                self._truths[v.name] = h
            else:
                h.image = rgba
        if h is not None and h.visible != show:
            h.visible = show
