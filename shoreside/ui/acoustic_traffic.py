"""The acoustic traffic in the scene: a ring per transmission and a mark per copy's fate at its receiver.

A ring grows from its sender at the (display) speed of sound and fades as it goes; a copy is a circle at
the receiver in its fate's colour, a cross when dropped. The state expires both.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from shoreside.state import FleetState, Mark
from shoreside.ui.drawing import FATE_RGB, Z_ICONS, Z_LINES, VehicleColours, circle, solid
from shoreside.ui.line_set import LineSet

__all__ = ["draw_traffic"]


def _mark_segments(m: Mark) -> npt.NDArray[np.float32]:
    if m.fate != "dropped":
        return circle(m.east_m, m.north_m, 9.0, Z_ICONS, 16)
    d = 7.0
    return np.array(
        [[[m.east_m - d, m.north_m - d, Z_ICONS], [m.east_m + d, m.north_m + d, Z_ICONS]],
         [[m.east_m - d, m.north_m + d, Z_ICONS], [m.east_m + d, m.north_m - d, Z_ICONS]]],
        np.float32,
    )


def draw_traffic(st: FleetState, lines: Mapping[str, LineSet], colours: VehicleColours, wall_s: float) -> None:
    """Draw the rings and marks the state holds at wall time ``wall_s``."""
    segs, cols = [], []
    for ring in st.rings:
        r = st.ring_radius_m(ring, wall_s)
        if r <= 0.0 or r > ring.max_radius_m:
            continue
        s = circle(ring.origin_east_m, ring.origin_north_m, r, Z_LINES + 0.2)
        fade = 1.0 - 0.6 * r / ring.max_radius_m
        segs.append(s)
        cols.append(solid((np.array(colours.of(ring.sender)) * fade).astype(np.uint8), s.shape))
    lines["rings"].set_parts(segs, cols)
    segs, cols = [], []
    for m in st.marks:
        s = _mark_segments(m)
        segs.append(s)
        cols.append(solid(FATE_RGB.get(m.fate, (200, 200, 200)), s.shape))
    lines["marks"].set_parts(segs, cols)
