"""The viser line-set wrapper: one line-segments node whose content is replaced as a whole.

Also the dashboard's table of overlay line sets (one per kind, under ``/overlay/``) with their
thickness in screen pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from shoreside.ui import scene_paths

__all__ = ["OVERLAY_THICKNESS_PX", "LineSet", "overlay_line_sets"]

OVERLAY_THICKNESS_PX: Final[dict[str, float]] = {
    "true_tracks": 1.5,
    "plans_flown": 1.0,
    "plans_current": 3.0,
    "plans_future": 1.5,
    "rings": 2.0,
    "marks": 2.5,
    "graph_poses": 2.5,
    "graph_ellipses": 1.2,
    "graph_window": 3.0,
    "graph_teammates": 2.0,
    "graph_odometry": 2.5,
    "graph_ranges": 1.5,
    "graph_lost": 1.5,
    "graph_true": 1.5,
    "surfacings": 2.0,
}
"""Each overlay's line thickness, screen px."""


class LineSet:
    """One line-segments node (created on first use), hidden when it has nothing to draw.

    Args:
        server: The viser server.
        name: The node's scene path.
        thickness: Line thickness, screen px.
    """

    def __init__(self, server: Any, name: str, thickness: float = 2.0) -> None:
        self.server, self.name, self.thickness = server, name, thickness
        self.handle: Any = None

    def set(self, segments: npt.NDArray[np.float32], colors: npt.NDArray[np.uint8] | tuple[int, int, int]) -> None:
        """Show ``(k, 2, 3)`` segments with one colour, or one per point (``(k, 2, 3)`` uint8)."""
        if len(segments) == 0:
            if self.handle is not None:
                self.handle.visible = False
            return
        cols = np.asarray(colors, dtype=np.uint8)
        if cols.ndim == 1:
            cols = np.broadcast_to(cols, segments.shape).copy()
        # points and colours go to the browser as two updates: a new segment count goes as one new node,
        # so the browser never pairs arrays of different lengths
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

    def set_parts(self, segs: Sequence[npt.NDArray[np.float32]], cols: Sequence[npt.NDArray[np.uint8]]) -> None:
        """Show the parts (each ``(k_i, 2, 3)``, with its colours) joined; hide the node when there are none."""
        if segs:
            self.set(np.concatenate(segs), np.concatenate(cols))
        else:
            self.set(np.zeros((0, 2, 3), np.float32), (0, 0, 0))


def overlay_line_sets(server: Any) -> dict[str, LineSet]:
    """Every overlay's line set, by kind (nothing is sent to the browser until one is first set)."""
    return {k: LineSet(server, scene_paths.overlay(k), t) for k, t in OVERLAY_THICKNESS_PX.items()}
