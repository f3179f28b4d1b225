"""The coverage colour scale: a perceptual palette (viridis) as a 256-entry lookup table, and its legend.

Map images arrive as uint8 P(W ≥ w_th) scaled to 0–255 (``MapImage.image``); :func:`colorize` turns one
into RGBA for viser. The same table is what a test reads back from a screenshot (:func:`palette_values`).
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import numpy.typing as npt

__all__ = ["LUT", "colorize", "legend_html", "palette_values"]


def _viridis() -> npt.NDArray[np.uint8]:
    from matplotlib import colormaps

    rgb = colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.asarray(np.round(rgb * 255.0), dtype=np.uint8)


LUT: Final[npt.NDArray[np.uint8]] = _viridis()
"""(256, 3) uint8 RGB of value ``i / 255``."""


def colorize(image_u8: npt.NDArray[np.uint8], alpha: int = 255) -> npt.NDArray[np.uint8]:
    """RGBA of a map image for viser.

    Args:
        image_u8: ``(rows, cols)`` uint8, row 0 south (the ``MapImage`` layout).
        alpha: Opacity of every cell, 0–255.

    Returns:
        ``(rows, cols, 4)`` uint8, row 0 still south: viser (1.1.1) draws an image's row 0 at the plane's
        -y edge, which in the dashboard's scene (x east, y north) is the south edge, so no flip.
    """
    rgb = LUT[np.asarray(image_u8, dtype=np.uint8)]
    out = np.empty((*rgb.shape[:2], 4), dtype=np.uint8)
    out[..., :3] = rgb
    out[..., 3] = alpha
    return out


def palette_values(rgb: npt.NDArray[np.uint8], max_distance: float = 12.0) -> npt.NDArray[np.float64]:
    """The scale value in [0, 1] of each pixel, or NaN where the colour is not on the scale.

    Args:
        rgb: ``(..., 3)`` uint8 pixels (for example a screenshot's).
        max_distance: Largest RGB distance to the nearest palette entry that still counts as on the scale.
    """
    from scipy.spatial import cKDTree

    px = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    dist, idx = _tree(cKDTree).query(px, distance_upper_bound=max_distance)
    out = np.where(np.isfinite(dist), np.minimum(idx, 255) / 255.0, np.nan)
    return out.reshape(np.asarray(rgb).shape[:-1])


_TREE: list[Any] = []


def _tree(kdtree: type) -> Any:
    if not _TREE:
        _TREE.append(kdtree(LUT.astype(np.float64)))
    return _TREE[0]


def legend_html(
    label: str, threshold: float | None = None, ticks: tuple[str, ...] = ("0", "0.25", "0.5", "0.75", "1")
) -> str:
    """An HTML colour bar of the scale with ``label``, an optional marked threshold (as a fraction of the
    bar) and evenly spaced tick labels (the values the bar's ends and quarters stand for)."""
    stops = ", ".join(
        f"rgb({r},{g},{b}) {100 * i / 255:.0f}%" for i, (r, g, b) in enumerate(LUT.tolist()) if i % 32 == 0 or i == 255
    )
    mark = ""
    if threshold is not None:
        mark = (
            f'<div style="position:absolute;left:{100 * threshold:.0f}%;top:-2px;height:18px;'
            'border-left:2px solid #d33"></div>'
        )
    return (
        '<div class="fleet-colour-scale" style="font-size:0.8em;padding:2px 0 6px 0">'
        f'<div style="margin-bottom:2px"><b>{label}</b></div>'
        f'<div style="position:relative;height:14px;background:linear-gradient(to right, {stops});'
        f'border:1px solid #888">{mark}</div>'
        '<div style="display:flex;justify-content:space-between">'
        + "".join(f"<span>{t}</span>" for t in ticks)
        + "</div></div>"
    )
