"""The dashboard in a real browser, against a synthetic two-vehicle fleet on loopback Zenoh.

The fleet is real Zenoh with the real channel emulator (``ChannelRouter``), two vehicles whose own cores
build their coverage maps as they survey, and a simulator peer publishing the truth; the dashboard is the
``fleet dashboard`` process; the browser is Debian's chromium. Waits are on what the page shows, each
bounded in time; nothing asserts on wall-clock durations.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from dashboard_helpers import (
    ARTEFACTS,
    REPO,
    TWO_VEHICLES,
    VIEWPORT,
    DashboardProcess,
    StalledClient,
    covered_fractions,
    free_port,
    link_counters,
    load,
    map_times,
    mission_time,
    open_page,
    screenshot,
    stop_fleet_at,
    wait_for,
)

from simulation.synthetic_fleet import SyntheticFleet

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]
TIME_SCALE = 20.0
WAIT_S = 90.0


@pytest.fixture(scope="module")
def fleet_and_page(browser: Any) -> Iterator[tuple[SyntheticFleet, DashboardProcess, Any]]:
    cfg = load()
    with SyntheticFleet(cfg, time_scale=TIME_SCALE) as fleet:
        dash = DashboardProcess(TWO_VEHICLES, fleet.endpoint, free_port())
        ctx, page = open_page(browser, dash.url, WAIT_S)
        try:
            yield fleet, dash, page
        finally:
            ctx.close()
            code = dash.close()
            assert fleet.failure is None, f"the synthetic fleet failed: {fleet.failure}"
            assert code in (0, -15), f"dashboard exited {code}: {dash.stderr.getvalue()[-2000:]}"


def test_page_shows_both_coverage_maps_and_the_colour_scale(fleet_and_page: tuple[Any, Any, Any]) -> None:
    fleet, _, page = fleet_and_page
    cfg = fleet.cfg
    wait_for(page, "a map from both vehicles", lambda: len(map_times(page)) == 2)
    scale = page.locator(".fleet-colour-scale")
    assert scale.is_visible()
    assert "P(W ≥ w_th)" in scale.inner_text()
    bar = screenshot_of(page, scale)
    assert len(np.unique(bar.reshape(-1, 3), axis=0)) > 50, "the colour bar is not a gradient"

    def both_drawn() -> dict[str, tuple[float, float]] | None:
        fr = covered_fractions(screenshot(page), cfg)
        return fr if all(on > 0.6 for on, _ in fr.values()) else None

    fr = wait_for(page, "both maps drawn in their workspaces", both_drawn)
    assert set(fr) == set(cfg.vehicles)


def screenshot_of(page: Any, locator: Any) -> np.ndarray:
    """The pixels of one element, cut from a screenshot of the page.

    An element's own screenshot first scrolls it into view and waits for it to hold still, which on a
    loaded machine took longer than the test allows; a cut from the page's screenshot needs neither.
    """
    box = locator.bounding_box()
    assert box is not None, "the element is not on the page"
    shot = screenshot(page)
    x0, y0 = max(int(box["x"]), 0), max(int(box["y"]), 0)
    return shot[y0 : int(box["y"] + box["height"]), x0 : int(box["x"] + box["width"])]


def test_covered_area_grows_between_two_screenshots(fleet_and_page: tuple[Any, Any, Any]) -> None:
    fleet, _, page = fleet_and_page
    cfg = fleet.cfg
    wait_for(page, "a map from both vehicles", lambda: len(map_times(page)) == 2)
    t0 = mission_time(page)
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    first = covered_fractions(screenshot(page, ARTEFACTS / "coverage_first.png"), cfg)
    wait_for(page, "three mission minutes", lambda: min(map_times(page).values()) >= t0 + 180.0)
    page.wait_for_timeout(1500)  # one more map period: the newest map is drawn
    second = covered_fractions(screenshot(page, ARTEFACTS / "coverage_second.png"), cfg)
    for name in cfg.vehicles:
        assert second[name][1] > first[name][1] + 0.01, f"{name}: covered pixels {first[name][1]:.3f} -> {second[name][1]:.3f}"


def test_fault_console_full_loss_stops_deliveries(fleet_and_page: tuple[Any, Any, Any]) -> None:
    _, _, page = fleet_and_page
    wait_for(page, "deliveries on both links", lambda: len(link_counters(page)) == 2 and all(d > 0 for d, _, _ in link_counters(page).values()))
    page.get_by_role("button", name="100 % loss, all links").click()
    applied = page.locator(".fleet-faults-applied")
    wait_for(page, "the emulator to report 100 % loss applied",
             lambda: "bernoulli (p=1)" in (applied.get_attribute("data-active") or ""))
    assert "p=1" in applied.inner_text()
    t_applied = mission_time(page)
    events = page.locator(".fleet-events").inner_text()
    assert "requested" in events and "emulator applied" in events
    # copies already on the water when the fault was applied may still arrive: let them land
    wait_for(page, "in-flight copies to land", lambda: mission_time(page) >= t_applied + 30.0)
    before = link_counters(page)
    wait_for(page, "several TDMA cycles", lambda: mission_time(page) >= t_applied + 150.0)
    page.wait_for_timeout(1000)
    after = link_counters(page)
    for link in before:
        assert after[link][0] == before[link][0], f"{link}: delivered {before[link][0]} -> {after[link][0]}"
        assert after[link][2] > before[link][2], f"{link}: no traffic after the fault ({before[link]} -> {after[link]})"
    page.get_by_role("button", name="clear all faults").click()
    wait_for(page, "the faults to be cleared", lambda: applied.get_attribute("data-active") == "")


def test_full_dashboard_screenshot_is_saved(fleet_and_page: tuple[Any, Any, Any]) -> None:
    _, _, page = fleet_and_page
    wait_for(page, "a map from both vehicles", lambda: len(map_times(page)) == 2)
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTEFACTS / "dashboard.png"
    shot = screenshot(page, path)
    assert path.stat().st_size > 50_000 and shot.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
    if os.environ.get("FLEET_UPDATE_DOCS_SCREENSHOT") == "1":
        shutil.copyfile(path, REPO / "docs" / "dashboard.png")


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) / 1024.0 for line in f if line.startswith("VmRSS:"))


def test_stalled_and_closed_browsers_slow_neither_the_dashboard_nor_the_fleet(
    fleet_and_page: tuple[Any, Any, Any], browser: Any
) -> None:
    fleet, dash, page = fleet_and_page
    wait_for(page, "a map from both vehicles", lambda: len(map_times(page)) == 2)
    rss0 = _rss_mb(dash.proc.pid)
    missed0, maps0 = fleet.missed_slots, dict(fleet.published)
    stalled = [StalledClient(dash.url) for _ in range(3)]
    try:
        ctx, other = open_page(browser, dash.url)  # a browser that goes away mid-stream
        wait_for(other, "the second browser's maps", lambda: len(map_times(other)) == 2)
        ctx.close()
        t0 = min(map_times(page).values())
        wait_for(page, "four mission minutes of maps while browsers stall", lambda: min(map_times(page).values()) >= t0 + 240.0)
        wedged = [c.unread_bytes() for c in stalled]
    finally:
        for c in stalled:
            c.close()
    assert all(n > 0 for n in wedged), f"the stalled clients' buffers hold {wedged} B: they were not stalled"
    assert dash.proc.poll() is None, "the dashboard died"
    # The fleet shares the machine's two cores with the browsers and anything else running: a single slot
    # late from outside load is not the dashboard's doing; a stalled browser that slowed the fleet would
    # make it fall behind slot after slot.
    assert fleet.failure is None and fleet.missed_slots - missed0 <= 1, "the fleet fell behind its clock"
    assert all(fleet.published[k] > maps0[k] for k in ("map", "graph", "status", "tx"))
    assert _rss_mb(dash.proc.pid) < rss0 + 100.0, "the dashboard's memory grew with the stalled browsers"


def test_restarted_dashboard_catches_up_from_latest_state(browser: Any) -> None:
    cfg = load()
    with SyntheticFleet(cfg, time_scale=TIME_SCALE) as fleet:
        stop_fleet_at(fleet, 200.0, WAIT_S)  # nothing is published from now on: only the latest-state queryables answer
        last = {r.name: r.t_s for r in fleet.runs}
        dash = DashboardProcess(TWO_VEHICLES, fleet.endpoint, free_port())
        ctx, page = open_page(browser, dash.url, WAIT_S)
        try:
            got = wait_for(page, "the caught-up maps", lambda: map_times(page) if len(map_times(page)) == 2 else None, 30.0)
            for name, t in got.items():
                assert t >= last[name] - 60.0, f"{name}: map at {t} s, the vehicle was at {last[name]} s"

            seen: list[dict[str, tuple[float, float]]] = []

            def drawn() -> bool:
                seen.append(covered_fractions(screenshot(page), cfg))
                return all(on > 0.6 for on, _ in seen[-1].values())

            try:
                wait_for(page, "the caught-up maps drawn", drawn, 60.0)
            except AssertionError as exc:
                raise AssertionError(f"{exc}; on-scale and covered pixel fractions seen: {seen[-3:]}") from None
            ARTEFACTS.mkdir(parents=True, exist_ok=True)
            (ARTEFACTS / "catch_up.json").write_text(json.dumps({"maps_t_s": got, "vehicles_t_s": last}))
        finally:
            ctx.close()
            dash.close()
