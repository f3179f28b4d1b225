"""Fault console commands, the colour scale and the camera projection."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.wire.codec import decode, encode
from fleet.wire.messages import FaultCommand
from shoreside.colormap import LUT, colorize, legend_html, palette_values
from shoreside.scenarios import ALL_LINKS, clear_command, link_choices, parse_link, scenarios, set_command
from shoreside.view import top_view


def test_every_scenario_builds_commands_that_round_trip() -> None:
    for sc in scenarios(("a", "b", "c")):
        cmds = sc.commands()
        assert cmds, sc.name
        for c in cmds:
            assert decode(encode(c), FaultCommand) == c
    names = [s.name for s in scenarios(("a", "b"))]
    assert "vehicle a silent" in names and "50 % bursty loss for 5 minutes" in names


def test_silent_vehicle_blacks_out_each_of_its_links() -> None:
    sc = next(s for s in scenarios(("a", "b", "c")) if s.name == "vehicle b silent")
    cmds = sc.commands()
    assert {c.link for c in cmds} == {("b", "a"), ("b", "c")}
    assert all(c.blackout is True and c.both_ways for c in cmds)


def test_timed_scenario_has_its_duration() -> None:
    sc = next(s for s in scenarios(("a", "b")) if s.name.startswith("50 %"))
    assert sc.duration_s == 300.0
    (cmd,) = sc.commands()
    assert cmd.loss_model == "gilbert" and cmd.loss_probability == 0.5 and cmd.burst_packets == 4.0


def test_console_validation() -> None:
    with pytest.raises(ValueError):
        set_command(link=None, loss_model="bernoulli", loss_probability=1.5)
    with pytest.raises(ValueError):
        set_command(link=None, loss_model="nonsense")
    keep = set_command(link=("a", "b"), loss_model="keep", loss_probability=0.3, rate=2)
    assert keep.loss_model is None and keep.loss_probability is None and keep.rate == 2
    assert clear_command().action == "clear"
    assert link_choices(("a", "b", "c"))[0] == ALL_LINKS and len(link_choices(("a", "b", "c"))) == 4
    assert parse_link("a <-> b") == ("a", "b") and parse_link(ALL_LINKS) is None
    with pytest.raises(ValueError):
        parse_link("a, b")
    a, b = set_command(link=None, blackout=True), set_command(link=None, blackout=True)
    assert a.request_id != b.request_id


def test_colour_scale_reads_back_from_pixels() -> None:
    img = np.arange(256, dtype=np.uint8).reshape(16, 16)
    rgba = colorize(img)
    assert rgba.shape == (16, 16, 4) and (rgba[..., 3] == 255).all()
    assert (rgba[0, :, :3] == LUT[img[0]]).all()  # row 0 stays row 0: viser draws it at the south edge
    vals = palette_values(rgba[..., :3])
    assert np.allclose(vals, img / 255.0, atol=2 / 255)
    assert np.isnan(palette_values(np.array([[255, 0, 0]], np.uint8))).all()
    assert "P(W" in legend_html("P(W ≥ w_th)", 0.5)


def test_top_view_projects_the_fleet_area_left_of_the_panel() -> None:
    bounds = (50.0, 450.0, -310.0, -60.0)
    v = top_view(bounds, aspect=16 / 9, panel_fraction=0.3)
    w, h = 1600, 900
    x0, y0 = v.project(bounds[0], bounds[3], w, h)
    x1, y1 = v.project(bounds[1], bounds[2], w, h)
    assert 0 <= x0 < x1 <= 0.7 * w and 0 <= y0 < y1 <= h
    cx, cy = v.project(v.center_east_m, v.center_north_m, w, h)
    assert (cx, cy) == (w / 2, h / 2)
