"""``fleet replay --mcap``: a recorded mission in the dashboard, in Debian's chromium.

The recording is made in process (the runner's vehicles, their telemetry as the agents build it); the
replay shows both coverage maps growing with the mission time, pauses on the replay panel's button, and a
seek back to an earlier time shows the earlier, smaller maps. A screenshot is kept as an artefact (and,
with ``FLEET_DOCS_SCREENSHOT=1``, as ``docs/recording_replay.png``).
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from dashboard_helpers import (
    ARTEFACTS,
    REPO,
    covered_fractions,
    dashboard_url,
    free_port,
    hide_notifications,
    map_times,
    mission_time,
    open_page,
    screenshot,
    wait_for,
)

from fleet.config import load_config

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

CONFIG = REPO / "configs" / "two_vehicles.toml"
SETS = ['vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
        'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"', "planner.turn_margin_m=15.0",
        'runtime.fleet_id="replay"']


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sys.path.insert(0, str(REPO))
    from tests.integration.in_process_recording import record_in_process

    path = tmp_path_factory.mktemp("rec") / "mission.mcap"
    record_in_process(load_config(CONFIG, SETS), path, CONFIG, SETS, every_s=5.0)
    return path


_CLICK_PAUSE = "() => [...document.querySelectorAll('button')].find(b => b.textContent.trim() === 'Pause').click()"
_TYPE_100 = """() => { const el = document.querySelector('input[inputmode=decimal]');
    const set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
    set.call(el, '100'); el.dispatchEvent(new Event('input', {bubbles: true}));
    el.dispatchEvent(new KeyboardEvent('keydown', {key: 'Enter', bubbles: true})); el.blur(); return el.value; }"""
"""Clicks the replay panel's Pause button; types 100 into its mission-time box (the first number box of the
panel, which comes first). Through the DOM rather than playwright's click and fill, whose checks for a still,
visible element time out on a dashboard that redraws all the time on a loaded machine."""


def _covered(page: object, cfg: object, at_least: float) -> dict[str, tuple[float, float]] | None:
    got = covered_fractions(screenshot(page), cfg)
    return got if min(c[1] for c in got.values()) > at_least else None


def test_a_recorded_mission_plays_back_into_the_dashboard_with_pause_and_seek(browser: object, recording: Path) -> None:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "commands.cli", "replay", "--mcap", str(recording), "--speed", "20", "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=REPO)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout or []], daemon=True).start()
    try:
        url = dashboard_url(lines, proc, 90.0)
        assert url is not None, "fleet replay printed no dashboard URL"
        ctx, page = open_page(browser, url)
        try:
            cfg = load_config(CONFIG, SETS)
            wait_for(page, "both maps", lambda: len(map_times(page)) == 2 and mission_time(page) > 250)
            page.evaluate(_CLICK_PAUSE)
            wait_for(page, "the replay paused", lambda: page.get_by_role("button", name="Play").count() > 0)
            page.wait_for_timeout(1500)  # the last maps before the pause are drawn
            t_paused = mission_time(page)
            assert t_paused > 0
            grown = wait_for(page, "maps on the page", lambda: _covered(page, cfg, 0.2))
            shot_path = REPO / "docs" / "recording_replay.png" if os.environ.get("FLEET_DOCS_SCREENSHOT") == "1" \
                else ARTEFACTS / "replay.png"
            screenshot(page, shot_path)
            page.wait_for_timeout(1500)
            assert mission_time(page) == t_paused  # paused: the mission clock stands still
            # Seek back to 100 s (the slider's number box on the replay panel): the dashboard starts over there.
            typed = page.evaluate(_TYPE_100)
            assert typed == "100"
            page.wait_for_timeout(3000)
            page.reload()
            hide_notifications(page)
            wait_for(page, "the earlier maps", lambda: 0 < mission_time(page) < min(t_paused - 60, 160)
                     and len(map_times(page)) == 2, timeout_s=60.0)
            earlier = covered_fractions(screenshot(page, ARTEFACTS / "replay_seek.png"), cfg)
            assert all(earlier[n][1] < grown[n][1] for n in grown), (earlier, grown)
        finally:
            ctx.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
