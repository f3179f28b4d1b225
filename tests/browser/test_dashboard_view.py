"""The dashboard's first view in a real browser: every workspace framed on screen, left of the panel.

The dashboard runs with no fleet behind it (its router endpoint has nobody listening; it joins as its identity
all the same), so the scene
holds only what it draws from the config: each workspace's outline in its vehicle's colour. The page is
a 1600 x 1000 browser (16:10, taller than the other tests' 16:9). The outlines are found on the screen
by their colour, independently of the dashboard's view maths, and then compared with them.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from dashboard_helpers import (
    ARTEFACTS,
    TWO_VEHICLES,
    DashboardProcess,
    SceneWire,
    dashboard_view,
    free_port,
    load,
    open_page,
    screenshot,
    wait_for,
    workspaces,
)

from shoreside.ui import scene_paths as paths
from shoreside.ui.drawing import VEHICLE_RGB

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]
VIEWPORT_16_10 = {"width": 1600, "height": 1000}


@pytest.fixture(scope="module")
def empty_dashboard(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, SceneWire]]:
    from tests.integration.fleet_processes import make_credentials

    creds = make_credentials(tmp_path_factory.mktemp("view") / "credentials")
    dash = DashboardProcess(TWO_VEHICLES, f"tls/127.0.0.1:{free_port()}", free_port(),
                            ["--no-catch-up", "--credentials", str(creds)])
    wire = SceneWire()
    ctx, page = open_page(browser, dash.url, wire=wire, viewport=VIEWPORT_16_10)
    try:
        yield page, wire
    finally:
        ctx.close()
        code = dash.close()
        assert code in (0, -15), f"dashboard exited {code}: {dash.stderr.getvalue()[-2000:]}"


GIZMO_PX = 90
"""viser draws its axes (red, green, blue) in this square at the canvas's bottom-left corner."""


def _side_drawn(band: np.ndarray) -> float:
    """Share of a side's length with outline pixels, from a band of pixels along it (``(length, across)``)."""
    return float(band.any(axis=1).mean()) if band.size else 0.0


def outlines_on_screen(shot: np.ndarray, panel_left_px: float, names: list[str]) -> dict[str, Any]:
    """Per vehicle (in the config's order, which hands out the colours), from the colours on the screen:
    its outline's box ``(x0, x1, y0, y1)`` px and the share of each side drawn (None when no side of it
    is on the screen).

    The north and south sides are the rows where the vehicle's colour runs furthest; the box spans them.
    A side shared with the neighbouring workspace may be drawn in either colour.
    """
    h = shot.shape[0]
    near = [np.linalg.norm(shot.astype(np.float64) - VEHICLE_RGB[i], axis=2) < 45.0 for i in range(len(names))]
    for mask in near:
        mask[:, int(panel_left_px) :] = False  # the panel's own swatches of the colours
        mask[h - GIZMO_PX :, :GIZMO_PX] = False
    outline = np.logical_or.reduce(near)
    out: dict[str, Any] = {}
    for name, mask in zip(names, near, strict=True):
        runs = mask.sum(axis=1)
        rows = np.nonzero(runs >= 0.5 * runs.max())[0] if runs.max() >= 20 else []
        if len(rows) == 0:
            out[name] = None
            continue
        y0, y1 = int(rows.min()), int(rows.max())
        xs = np.nonzero(mask[rows].any(axis=0))[0]
        x0, x1 = int(xs.min()), int(xs.max())
        out[name] = {"box": (x0, x1, y0, y1), "sides": {
            "north": _side_drawn(outline[max(y0 - 1, 0) : y0 + 2, x0 + 3 : x1 - 2].T),
            "south": _side_drawn(outline[y1 - 1 : y1 + 2, x0 + 3 : x1 - 2].T),
            "west": _side_drawn(outline[y0 + 3 : y1 - 2, max(x0 - 1, 0) : x0 + 2]),
            "east": _side_drawn(outline[y0 + 3 : y1 - 2, x1 - 1 : x1 + 2]),
        }}
    return out


def test_first_view_frames_both_workspaces_at_16_by_10(empty_dashboard: tuple[Any, SceneWire]) -> None:
    page, wire = empty_dashboard
    cfg = load()
    wss = workspaces(cfg)
    names = list(wss)
    wait_for(page, "the workspace outlines in the scene",
             lambda: all(len(wire.segments(paths.workspace_outline(n))) == 4 for n in names), 60.0)
    panel = page.get_by_test_id("floating-panel")
    box = panel.bounding_box()
    assert box is not None, "no control panel on the page"
    h, w = VIEWPORT_16_10["height"], VIEWPORT_16_10["width"]
    seen: list[dict[str, Any]] = []

    def framed() -> bool:
        seen.append(outlines_on_screen(screenshot(page), box["x"], names))
        for o in seen[-1].values():
            if o is None:
                return False
            x0, x1, y0, y1 = o["box"]
            inside = x0 >= 3 and y0 >= 3 and x1 <= box["x"] - 3 and y1 <= h - 4
            # the vehicle's name, at the north-west corner, hides a little of the north side
            if not inside or min(o["sides"].values()) < 0.85:
                return False
        return True

    try:
        wait_for(page, "both workspaces' outlines whole on the screen", framed, 60.0)
    except AssertionError as exc:
        raise AssertionError(f"{exc}; outlines seen last: {seen[-1] if seen else None}") from None
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    screenshot(page, ARTEFACTS / "first_view_16_10.png")
    view = dashboard_view(cfg, VIEWPORT_16_10)
    for name, ws in wss.items():
        e0, e1, n0, n1 = ws.bounds_m
        (px0, py0), (px1, py1) = view.project(e0, n1, w, h), view.project(e1, n0, w, h)
        x0, x1, y0, y1 = seen[-1][name]["box"]
        # the view maths place each outline where the browser drew it, to a pixel or two of line width
        assert max(abs(x0 - px0), abs(x1 - px1), abs(y0 - py0), abs(y1 - py1)) <= 4.0, (name, (x0, x1, y0, y1), (px0, px1, py0, py1))
