"""Polyline legs in the track frame: vertices, the chord frame and offsets along the leg."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.config import VehicleConfig
from vehicle_agent.track_frame import TrackFrame

FRAME = TrackFrame(VehicleConfig().polygon, 0.0, 40.0, -40.0)  # u = north, v = east, sweep eastwards


def test_a_flat_profile_makes_a_straight_leg() -> None:
    leg = FRAME.make_polyline_leg(2, np.array([-340.0, -200.0, -30.0]), np.full(3, 80.0), 1, 80.0)
    assert leg.straight and leg == FRAME.make_leg(2, 80.0, 1, -340.0, -30.0)
    s, left = leg.lateral_profile()
    assert s == pytest.approx([0.0, 310.0]) and left == pytest.approx([0.0, 0.0])
    assert FRAME.leg_offsets(leg, np.array([-400.0, -100.0])) == pytest.approx([80.0, 80.0])


@pytest.mark.parametrize("direction", [1, -1])
def test_a_polyline_leg_in_the_chord_frame(direction: int) -> None:
    u = np.array([-340.0, -310.0, -185.0, -60.0, -30.0])
    v = np.array([70.0, 70.0, 72.0, 74.5, 74.5])
    leg = FRAME.make_polyline_leg(0, u, v, direction, 72.0)
    assert not leg.straight and leg.v_m == 72.0 and leg.direction == direction
    first, last = leg.waypoints_en_m[0], leg.waypoints_en_m[-1]
    assert first == pytest.approx((leg.start_east_m, leg.start_north_m))
    assert last == pytest.approx((leg.end_east_m, leg.end_north_m))
    assert FRAME.leg_u(leg) == pytest.approx((-340.0, -30.0)[::direction])
    np.testing.assert_allclose(FRAME.leg_offsets(leg, u), v)
    assert FRAME.leg_offsets(leg, np.array([-500.0, 0.0])) == pytest.approx([70.0, 74.5])
    s, left = leg.lateral_profile()
    assert s[0] == 0.0 and s[-1] == pytest.approx(leg.length_m) and np.all(np.diff(s) > 0.0)
    assert left[0] == pytest.approx(0.0) and left[-1] == pytest.approx(0.0, abs=1e-9)
    # Left of travel: eastwards is left when heading south (direction -1) and right when heading north.
    chord_v = np.interp(u, [-340.0, -30.0], [70.0, 74.5])
    expect = (v - chord_v) * (-direction)
    along = np.abs(u - u[::direction][0])
    np.testing.assert_allclose(np.interp(along, s, left), expect, atol=0.01)
