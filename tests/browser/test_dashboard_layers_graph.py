"""The coverage layers and the pose graph in a real browser, over a synthetic two-vehicle fleet held still.

The fleet (real Zenoh, the real channel emulator, the vehicles' own cores exchanging their cooperative
packets through it) surveys for a few mission minutes and is then stopped, with every topic published
once more as the cores are: the page then shows exactly what the test can compute from the cores, so
what is on the screen is compared with the maps and graphs themselves. Waits are on what the page
shows, each bounded in time.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from dashboard_helpers import (
    ARTEFACTS,
    TWO_VEHICLES,
    DashboardProcess,
    dashboard_view,
    free_port,
    load,
    map_times,
    open_page,
    screenshot,
    stop_fleet_at,
    wait_for,
)

from shoreside.colormap import palette_values
from shoreside.ui.drawing import LAYER_MEAN, LAYER_P
from simulation.synthetic_fleet import SyntheticFleet
from vehicle_agent.runtime import telemetry

pytestmark = pytest.mark.timeout(300)
TIME_SCALE = 20.0
WAIT_S = 90.0
MATE_RGB = np.array((60, 140, 230))  # the dashboard's colour of the second vehicle


@pytest.fixture(scope="module")
def still_fleet(browser: Any) -> Iterator[tuple[SyntheticFleet, Any]]:
    cfg = load()
    with SyntheticFleet(cfg, time_scale=TIME_SCALE) as fleet:
        stop_fleet_at(fleet, 300.0, WAIT_S)
        fleet.publish_latest()
        dash = DashboardProcess(TWO_VEHICLES, fleet.endpoint, free_port())
        ctx, page = open_page(browser, dash.url, WAIT_S)
        try:
            last = {r.name: r.t_s for r in fleet.runs}
            wait_for(page, "the fleet's latest maps", lambda: map_times(page) == last, 30.0)
            # copies still on the water when the fleet stopped land and their marks fade: a still scene
            mission = page.locator(".fleet-mission")
            wait_for(page, "no rings or marks", lambda: mission.get_attribute("data-transient") == "0", 30.0)
            yield fleet, page
        finally:
            ctx.close()
            code = dash.close()
            assert code in (0, -15), f"dashboard exited {code}: {dash.stderr.getvalue()[-2000:]}"


def choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the panel's dropdown ``label`` as an operator would."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def cell_samples(shot: np.ndarray, fleet: SyntheticFleet, name: str, step: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """On a grid of the vehicle's cells away from the edges: (value read back from the pixel at the cell's
    centre, the P(W >= w_th) image's value, the mean-confidence image's value), each in [0, 1]."""
    view = dashboard_view(fleet.cfg)
    m = telemetry.map_image(fleet.by_name[name].core)
    rows, cols = m.image.shape
    h, w = shot.shape[:2]
    got, p, mean = [], [], []
    for r in range(6, rows - 6, step):
        for c in range(6, cols - 6, step):
            x, y = view.project(m.origin_east_m + (c + 0.5) * m.cell_m, m.origin_north_m + (r + 0.5) * m.cell_m, w, h)
            got.append(palette_values(shot[round(y), round(x)][None, :])[0])
            p.append(m.image[r, c] / 255.0)
            mean.append(m.mean_image[r, c] / 255.0)
    g = np.array(got)
    on = np.isfinite(g)
    return g[on], np.array(p)[on], np.array(mean)[on]


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def test_switching_to_mean_confidence_draws_the_mean_confidence_image(still_fleet: tuple[SyntheticFleet, Any]) -> None:
    fleet, page = still_fleet
    mission = page.locator(".fleet-mission")
    wait_for(page, "the P(W >= w_th) layer", lambda: mission.get_attribute("data-layer") == LAYER_P)
    page.wait_for_timeout(1500)  # a map period: both maps drawn
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    before = screenshot(page, ARTEFACTS / "layer_p.png")
    choose(page, "layer", LAYER_MEAN)
    wait_for(page, "the mean-confidence layer", lambda: mission.get_attribute("data-layer") == LAYER_MEAN)
    assert "mean confidence" in page.locator(".fleet-colour-scale").inner_text()
    page.wait_for_timeout(1500)
    after = screenshot(page, ARTEFACTS / "layer_mean.png")
    for name in fleet.cfg.vehicles:
        got_p, p, mean = cell_samples(before, fleet, name)
        got_m, p2, mean2 = cell_samples(after, fleet, name)
        assert len(got_p) > 200 and len(got_m) > 200, f"{name}: the map is not on the colour scale"
        assert not np.allclose(p, mean, atol=0.05), "the two layers of this map do not differ"
        # each screenshot follows its own layer's image, and the layer switch changed the pixels
        assert _corr(got_p, p) > 0.9 and _corr(got_m, mean2) > 0.9, f"{name}: {_corr(got_p, p):.2f} {_corr(got_m, mean2):.2f}"
        assert np.abs(got_m - mean2).mean() < np.abs(got_m - p2).mean(), f"{name}: the mean layer shows P(W >= w_th)"
        assert np.abs(got_p - p).mean() < np.abs(got_p - mean).mean(), f"{name}: the P layer shows the mean"
    choose(page, "layer", LAYER_P)
    wait_for(page, "the P(W >= w_th) layer again", lambda: mission.get_attribute("data-layer") == LAYER_P)


def _window(shot: np.ndarray, x: float, y: float, r: int = 2) -> np.ndarray:
    h, w = shot.shape[:2]
    xa, xb, ya, yb = max(int(x) - r, 0), min(int(x) + r + 1, w), max(int(y) - r, 0), min(int(y) + r + 1, h)
    return shot[ya:yb, xa:xb].reshape(-1, 3).astype(np.float64)


def test_pose_graph_shows_the_teammates_odometry_factors(still_fleet: tuple[SyntheticFleet, Any]) -> None:
    fleet, page = still_fleet
    graph = page.locator(".fleet-graph")
    choose(page, "vehicle", "auv1")
    wait_for(page, "auv1's pose graph", lambda: graph.get_attribute("data-vehicle") == "auv1")
    expected = telemetry.pose_graph(fleet.by_name["auv1"].core, max_poses=60)
    assert len(expected.odometry) >= 1, "the vehicle received no odometry from its teammate"
    assert set(expected.odometry_teammates) == {"auv2"}
    n = int(graph.get_attribute("data-odometry") or 0)
    assert n == len(expected.odometry)
    segs = json.loads(graph.get_attribute("data-odometry-en") or "[]")
    assert len(segs) == n
    page.wait_for_timeout(1000)
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shown = screenshot(page, ARTEFACTS / "pose_graph_odometry.png")
    page.get_by_label("teammates' odometry", exact=True).click()
    wait_for(page, "the odometry factors hidden", lambda: graph.get_attribute("data-odometry") == "0")
    page.wait_for_timeout(1000)
    hidden = screenshot(page, ARTEFACTS / "pose_graph_no_odometry.png")
    page.get_by_label("teammates' odometry", exact=True).click()
    view = dashboard_view(fleet.cfg)
    h, w = shown.shape[:2]
    drawn = 0
    for e0, n0, e1, n1 in segs:
        x, y = view.project((e0 + e1) / 2.0, (n0 + n1) / 2.0, w, h)
        a, b = _window(shown, x, y), _window(hidden, x, y)
        changed = np.abs(a - b).sum(axis=1) > 60
        # the factor's line is there, in the teammate's (blue) colour, and only while it is shown
        if changed.any() and (a[changed][:, 2] > a[changed][:, 0] + 20).any():
            drawn += 1
    assert drawn >= max(1, (len(segs) + 1) // 2), f"{drawn} of {len(segs)} odometry factors drawn"
    far = np.abs(shown.astype(np.int16) - hidden.astype(np.int16)).sum(axis=2) > 60
    x0, x1 = sorted(view.project(min(min(s[0], s[2]) for s in segs) - 15, 0, w, h)[0:1] +
                    view.project(max(max(s[0], s[2]) for s in segs) + 15, 0, w, h)[0:1])
    far[:, int(x0) : int(x1) + 1] = False
    far[:, int(0.68 * w) :] = False  # the panel's text
    assert far.mean() < 0.001, f"hiding the odometry changed {far.mean():.4f} of the scene away from the factors"
