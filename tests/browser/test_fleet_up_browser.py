"""Acceptance against the real two-vehicle fleet: ``fleet up`` (emulator, agents, simulator, dashboard
as separate processes) on loopback, watched in Debian's chromium.

The page shows both coverage maps and their colour scale; the covered area measured on the pixels grows
over three mission minutes; the pose graph holds the odometry factors the agent received from its
teammate, and the layer switches to the mean confidence; one click on the fault console's 100 % loss makes the emulator apply it, and
the delivered counters stop rising while packets keep being sent; the full dashboard is saved as an
artefact. Every wait is on what the page shows, bounded in time.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from dashboard_helpers import (
    ARTEFACTS,
    REPO,
    TWO_VEHICLES,
    VIEWPORT,
    covered_fractions,
    dashboard_url,
    free_port,
    hide_notifications,
    link_counters,
    load,
    map_times,
    mission_time,
    screenshot,
    slow_page_timeouts,
    wait_for,
)

pytestmark = [pytest.mark.timeout(600), pytest.mark.slow]
TIME_SCALE = 10.0


class FleetUp:
    """``fleet up`` as a child process, its dashboard URL read from its output."""

    def __init__(self, out: Path) -> None:
        router = free_port()
        dash = free_port()
        cmd = [
            sys.executable, "-m", "commands.cli", "up", str(TWO_VEHICLES), "--out", str(out),
            "--time-scale", str(TIME_SCALE), "--timeout", "400",
            "--set", f'runtime.router_listen="tls/127.0.0.1:{router}"',
            "--set", f"runtime.dashboard_port={dash}",
        ]
        self.out = out
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=REPO,
            start_new_session=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def url(self, timeout_s: float = 90.0) -> str:
        url = dashboard_url(self.lines, self.proc, timeout_s)
        if url is None:
            raise AssertionError("fleet up printed no dashboard URL:\n" + "".join(self.output[-40:]))
        return url

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        logs = self.out / "logs"
        if logs.is_dir():
            shutil.copytree(logs, ARTEFACTS / "fleet_up_logs", dirs_exist_ok=True)


@pytest.fixture(scope="module")
def fleet_page(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    fleet = FleetUp(tmp_path_factory.mktemp("fleet_up"))
    ctx = None
    try:
        url = fleet.url()
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        slow_page_timeouts(page)
        page.goto(url, timeout=90_000)
        hide_notifications(page)
        yield page
    finally:
        if ctx is not None:
            ctx.close()
        fleet.close()


def test_real_fleet_maps_scale_and_growth(fleet_page: Any) -> None:
    page = fleet_page
    cfg = load()
    wait_for(page, "a map from both vehicles", lambda: len(map_times(page)) == 2, 120.0)
    assert page.locator(".fleet-colour-scale").is_visible()
    wait_for(page, "both maps drawn", lambda: all(on > 0.6 for on, _ in covered_fractions(screenshot(page), cfg).values()))
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    t0 = min(map_times(page).values())
    first = covered_fractions(screenshot(page, ARTEFACTS / "fleet_up_first.png"), cfg)
    wait_for(page, "three mission minutes", lambda: min(map_times(page).values()) >= t0 + 180.0, 120.0)
    page.wait_for_timeout(1500)
    second = covered_fractions(screenshot(page, ARTEFACTS / "fleet_up_second.png"), cfg)
    for name in cfg.vehicles:
        assert second[name][1] > first[name][1] + 0.01, f"{name}: {first[name][1]:.3f} -> {second[name][1]:.3f}"


def test_real_fleet_graph_has_teammate_odometry_and_the_mean_layer_switches(fleet_page: Any) -> None:
    page = fleet_page
    graph = page.locator(".fleet-graph")
    wait_for(page, "odometry factors from the teammate in the pose graph",
             lambda: int(graph.get_attribute("data-odometry") or 0) > 0, 180.0)
    assert int(graph.get_attribute("data-teammate-poses") or 0) >= 2
    page.get_by_label("layer", exact=True).click()
    page.get_by_role("option", name="mean confidence", exact=True).click()
    mission = page.locator(".fleet-mission")
    wait_for(page, "the mean-confidence layer", lambda: mission.get_attribute("data-layer") == "mean confidence")
    assert "mean confidence" in page.locator(".fleet-colour-scale").inner_text()
    page.get_by_label("layer", exact=True).click()
    page.get_by_role("option", name="estimate P(W ≥ w_th)", exact=True).click()
    wait_for(page, "the P(W >= w_th) layer", lambda: mission.get_attribute("data-layer") == "estimate P(W ≥ w_th)")


def test_real_fleet_full_loss_stops_deliveries(fleet_page: Any) -> None:
    page = fleet_page
    wait_for(
        page, "deliveries on both links",
        lambda: len(c := link_counters(page)) == 2 and all(d > 0 for d, _, _ in c.values()), 180.0,
    )
    page.get_by_role("button", name="100 % loss, all links").click()
    applied = page.locator(".fleet-faults-applied")
    wait_for(page, "the emulator to apply 100 % loss", lambda: "bernoulli (p=1)" in (applied.get_attribute("data-active") or ""))
    t_applied = mission_time(page)
    wait_for(page, "in-flight copies to land", lambda: mission_time(page) >= t_applied + 30.0)
    before = link_counters(page)
    wait_for(page, "several TDMA cycles", lambda: mission_time(page) >= t_applied + 150.0, 120.0)
    page.wait_for_timeout(1000)
    after = link_counters(page)
    for link in before:
        assert after[link][0] == before[link][0], f"{link}: delivered {before[link][0]} -> {after[link][0]}"
        assert after[link][2] > before[link][2], f"{link}: no packets after the fault"
    screenshot(page, ARTEFACTS / "fleet_up_dashboard.png")
    if os.environ.get("FLEET_UPDATE_DOCS_SCREENSHOT") == "1":
        shutil.copyfile(ARTEFACTS / "fleet_up_dashboard.png", REPO / "docs" / "dashboard.png")
