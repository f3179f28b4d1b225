"""OdometryBuilder: variances from the interval's real length, a DVL gap's unmeasured motion, bad readings."""

from __future__ import annotations

import math

import pytest

from fleet.config import NoiseConfig
from fleet.errors import NonFiniteReading
from fleet.rejections import RejectionCounter
from vehicle_agent.odometry import OdometryBuilder

NOISE = NoiseConfig(dvl_sigma_mps=0.02, heading_rw_sigma_deg_per_sqrt_s=0.06)


def builder(**kw: float) -> OdometryBuilder:
    return OdometryBuilder(NOISE, initial_heading_rad=0.0, rejections=RejectionCounter("t", strict=True), **kw)


def test_a_long_keyframe_gets_the_variance_of_its_real_interval() -> None:
    nominal = builder().build(1.0, 1.0, (1.0, 0.0), 0.0)
    long = builder().build(31.0, 31.0, (1.0, 0.0), 0.0)
    assert long.dx_m == pytest.approx(31.0)
    # DVL: (sigma dt)^2, so 31^2 times the nominal; heading random walk: q dt, so 31 times.
    assert long.cov[0, 0] == pytest.approx(31.0**2 * nominal.cov[0, 0])
    assert long.cov[2, 2] == pytest.approx(31.0 * nominal.cov[2, 2])
    assert nominal.cov[0, 0] == pytest.approx(0.02**2)


def test_a_dvl_gap_is_unmeasured_motion() -> None:
    b = builder(fallback_dvl_sigma_mps=0.5)
    gap = b.build(40.0, 40.0, (0.0, 0.0), 0.0, dvl_gap_s=40.0)
    assert gap.cov[0, 0] == pytest.approx((0.5 * 40.0) ** 2) and gap.cov[1, 1] == gap.cov[0, 0]
    partial = builder(fallback_dvl_sigma_mps=0.5).build(10.0, 10.0, (1.0, 0.0), 0.0, dvl_gap_s=4.0)
    assert partial.cov[0, 0] == pytest.approx((0.02 * 6.0) ** 2 + (0.5 * 4.0) ** 2)
    # Out-of-range gaps are clipped to the interval.
    assert builder().build(2.0, 2.0, (1.0, 0.0), 0.0, dvl_gap_s=-1.0).cov[0, 0] == pytest.approx((0.02 * 2) ** 2)
    assert builder(fallback_dvl_sigma_mps=0.5).build(2.0, 2.0, (1.0, 0.0), 0.0, dvl_gap_s=9.0).cov[0, 0] == \
        pytest.approx(1.0)


def test_nonfinite_readings_are_rejected_and_replaced() -> None:
    b = OdometryBuilder(NOISE, initial_heading_rad=0.0, rejections=RejectionCounter("t", strict=False))
    b.build(1.0, 1.0, (1.0, 0.5), 0.1)
    odo = b.build(2.0, 1.0, (math.nan, 0.0), math.inf)
    assert (odo.dx_m, odo.dy_m, odo.dtheta_rad) == (1.0, 0.5, 0.0)
    assert all(math.isfinite(v) for v in odo.cov.ravel())
    assert b.rejections.as_dict() == {"compass_nonfinite": 1, "dvl_nonfinite": 1}
    with pytest.raises(NonFiniteReading):
        builder().build(1.0, 1.0, (math.nan, 0.0), 0.0)
