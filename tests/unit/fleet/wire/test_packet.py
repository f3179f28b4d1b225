"""The cooperative acoustic packet codec: round trips within each field's precision, covariances that stay
symmetric positive definite, size bounds per team size, refusal of out-of-bounds values, and fuzzing."""

from __future__ import annotations

import binascii
import dataclasses
import itertools
import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError, FleetError
from fleet.rejections import RejectionCounter
from fleet.wire import packet as pc
from fleet.wire.bitpack import DecodeError, EncodeError
from fleet.wire.packet import (
    PACKET_VERSION,
    SLOT_MAX,
    CoopPacket,
    FixReport,
    PacketDecoder,
    PoseChange,
    RangeReport,
    TeammateReport,
    decode,
    encode,
    max_packet_bytes,
)

SIGMA_POS_ERR = pc.schema(2).root.fields[4].item.fields[2].fields[3].max_rel_error  # type: ignore[attr-defined]
SIGMA_TH_ERR = pc.schema(2).root.fields[4].item.fields[2].fields[5].max_rel_error  # type: ignore[attr-defined]
GPS_SIGMA_ERR = pc.schema(2).root.fields[5].field.fields[3].max_rel_error  # type: ignore[attr-defined]
DTHETA_STEP = 2 * math.pi / 2**pc.DTHETA_BITS


# --- building blocks ---------------------------------------------------------------------------------


def cov_from(sigmas: tuple[float, float, float], zs: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """Covariance from standard deviations and Fisher-z partial correlations (x-y, x-theta, y-theta|x)."""
    r_xy, r_xt, p = (math.tanh(z) for z in zs)
    r_yt = p * math.sqrt((1 - r_xy**2) * (1 - r_xt**2)) + r_xy * r_xt
    r = np.array([[1.0, r_xy, r_xt], [r_xy, 1.0, r_yt], [r_xt, r_yt, 1.0]])
    s = np.array(sigmas)
    return r * np.outer(s, s)


def partial_z(cov: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    s = np.sqrt(np.diag(cov))
    r = cov / np.outer(s, s)
    r_xy, r_xt, r_yt = r[0, 1], r[0, 2], r[1, 2]
    p = (r_yt - r_xy * r_xt) / math.sqrt((1 - r_xy**2) * (1 - r_xt**2))
    return np.arctanh(np.clip([r_xy, r_xt, p], -math.tanh(pc.Z_LIMIT), math.tanh(pc.Z_LIMIT)))


def whitened_log_error(cov: npt.NDArray[np.float64], est: npt.NDArray[np.float64]) -> float:
    """Largest |log eigenvalue| of cov^-1/2 est cov^-1/2: 0.1 means 10 % variance error in some direction."""
    lc = np.linalg.cholesky(cov)
    w = np.linalg.solve(lc, np.linalg.solve(lc, est).T)
    return float(np.max(np.abs(np.log(np.linalg.eigvalsh((w + w.T) / 2)))))


def assert_spd(cov: npt.NDArray[np.float64]) -> None:
    """Exactly symmetric, positive definite. Checked scale-free (on the correlation matrix), since the
    variances may span 20 orders of magnitude, beyond what a float64 eigensolver resolves on ``cov``."""
    assert cov.shape == (3, 3) and cov.dtype == np.float64
    assert np.array_equal(cov, cov.T)
    s = np.sqrt(np.diag(cov))
    assert np.all(s > 0)
    assert np.all(np.linalg.eigvalsh(cov / np.outer(s, s)) > 0)
    np.linalg.cholesky(cov)  # raises unless numerically positive definite


def dr_cov(n_steps: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """Covariance of a dead-reckoned change in pose: n 1-m odometry steps composed with the Pose2 Jacobians."""
    q = np.diag([0.02**2, 0.02**2, math.radians(0.06) ** 2])
    cov = np.zeros((3, 3))
    th = turn = 0.0
    for _ in range(n_steps):
        turn = 0.98 * turn + 0.01 * rng.normal()
        c, s = math.cos(th), math.sin(th)
        j1 = np.array([[1.0, 0.0, -s], [0.0, 1.0, c], [0.0, 0.0, 1.0]])
        j2 = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        cov = j1 @ cov @ j1.T + j2 @ q @ j2.T
        th += turn
    return cov


# --- hypothesis strategies ---------------------------------------------------------------------------


def log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.log(lo), math.log(hi)).map(lambda x: min(hi, max(lo, math.exp(x))))


@st.composite
def covariances(draw: st.DrawFn, zmax: float = 5.0) -> npt.NDArray[np.float64]:
    sig = (
        draw(log_uniform(pc.SIGMA_XY_MIN_M, pc.SIGMA_XY_MAX_M)),
        draw(log_uniform(pc.SIGMA_XY_MIN_M, pc.SIGMA_XY_MAX_M)),
        draw(log_uniform(pc.SIGMA_THETA_MIN_RAD, pc.SIGMA_THETA_MAX_RAD)),
    )
    zs = (draw(st.floats(-zmax, zmax)), draw(st.floats(-zmax, zmax)), draw(st.floats(-zmax, zmax)))
    return cov_from(sig, zs)


def pose_changes(zmax: float = 5.0) -> st.SearchStrategy[PoseChange]:
    return st.builds(
        PoseChange,
        st.floats(-pc.DXY_LIMIT_M, pc.DXY_LIMIT_M),
        st.floats(-pc.DXY_LIMIT_M, pc.DXY_LIMIT_M),
        st.floats(-20.0, 20.0),
        covariances(zmax),
    )


@st.composite
def packets(draw: st.DrawFn, n: int, zmax: float = 5.0) -> CoopPacket:
    sender = draw(st.integers(0, n - 1))
    slot = draw(st.integers(1, SLOT_MAX))
    earlier = st.integers(0, slot - 1)
    mates = []
    for v in range(n):
        if v == sender:
            continue
        rng = draw(
            st.none() | st.builds(RangeReport, earlier, st.floats(0.0, pc.RANGE_MAX_M), pose_changes(zmax))
        )
        mates.append(
            TeammateReport(v, draw(st.booleans()), draw(st.none() | earlier), draw(pose_changes(zmax)), rng)
        )
    fix = draw(
        st.none()
        | st.builds(
            FixReport,
            st.floats(0.0, pc.FIX_TIME_MAX_S),
            st.floats(-pc.EN_LIMIT_M, pc.EN_LIMIT_M),
            st.floats(-pc.EN_LIMIT_M, pc.EN_LIMIT_M),
            log_uniform(pc.GPS_SIGMA_MIN_M, pc.GPS_SIGMA_MAX_M),
            pose_changes(zmax),
        )
    )
    depth = draw(st.floats(pc.DEPTH_MIN_M, pc.DEPTH_MAX_M))
    return CoopPacket(sender, slot, depth, tuple(mates), fix)


# --- comparison within precision ---------------------------------------------------------------------


def assert_close_pose(a: PoseChange, b: PoseChange) -> None:
    assert abs(a.dx_m - b.dx_m) <= pc.DXY_RES_M / 2 + 1e-9
    assert abs(a.dy_m - b.dy_m) <= pc.DXY_RES_M / 2 + 1e-9
    assert abs(math.remainder(a.dtheta_rad - b.dtheta_rad, 2 * math.pi)) <= DTHETA_STEP / 2 + 1e-9
    assert -math.pi <= b.dtheta_rad < math.pi
    assert_spd(b.cov)
    sa = np.maximum(np.sqrt(np.diag(a.cov)), [pc.SIGMA_XY_MIN_M, pc.SIGMA_XY_MIN_M, pc.SIGMA_THETA_MIN_RAD])
    rel = np.sqrt(np.diag(b.cov)) / sa - 1.0
    assert np.all(np.abs(rel[:2]) <= SIGMA_POS_ERR + 1e-9)
    assert abs(rel[2]) <= SIGMA_TH_ERR + 1e-9
    assert np.all(np.abs(partial_z(a.cov) - partial_z(b.cov)) <= pc.Z_RES / 2 + 1e-6)


def assert_close(p: CoopPacket, q: CoopPacket) -> None:
    assert (q.sender, q.slot) == (p.sender, p.slot)
    assert abs(q.depth_m - p.depth_m) <= pc.DEPTH_RES_M / 2 + 1e-9
    assert len(q.teammates) == len(p.teammates)
    for a, b in zip(p.teammates, q.teammates, strict=True):
        assert (b.vehicle, b.ack, b.contact_slot) == (a.vehicle, a.ack, a.contact_slot)
        assert_close_pose(a.since_contact, b.since_contact)
        assert (a.range is None) == (b.range is None)
        if a.range is not None and b.range is not None:
            assert b.range.their_slot == a.range.their_slot
            assert abs(b.range.range_m - a.range.range_m) <= pc.RANGE_RES_M / 2 + 1e-9
            assert_close_pose(a.range.since_rx, b.range.since_rx)
    assert (p.fix is None) == (q.fix is None)
    if p.fix is not None and q.fix is not None:
        assert abs(q.fix.fix_time_s - p.fix.fix_time_s) <= 0.5
        assert abs(q.fix.east_m - p.fix.east_m) <= pc.EN_RES_M / 2 + 1e-9
        assert abs(q.fix.north_m - p.fix.north_m) <= pc.EN_RES_M / 2 + 1e-9
        assert abs(q.fix.sigma_m / p.fix.sigma_m - 1) <= GPS_SIGMA_ERR + 1e-9
        assert_close_pose(p.fix.since_fix, q.fix.since_fix)


# --- round trips -------------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(data=st.data(), n=st.sampled_from([1, 2, 3, 4, 8]))
def test_random_packets_roundtrip_within_precision(data: st.DataObject, n: int) -> None:
    p = data.draw(packets(n))
    wire = encode(p, n)
    assert len(wire) <= max_packet_bytes(n)
    q = decode(wire, n)
    assert_close(p, q)
    assert encode(q, n) == wire  # quantisation is idempotent: a decoded packet re-encodes to the same bytes


@settings(max_examples=300, deadline=None)
@given(covariances(zmax=5.0))
def test_covariance_roundtrip_stays_spd_everywhere(cov: npt.NDArray[np.float64]) -> None:
    p = CoopPacket(0, 5, 0.0, (TeammateReport(1, True, 3, PoseChange(0.0, 0.0, 0.0, cov)),))
    out = decode(encode(p, 2), 2).teammates[0].since_contact
    assert_close_pose(p.teammates[0].since_contact, out)


@settings(max_examples=300, deadline=None)
@given(covariances(zmax=1.5))
def test_covariance_roundtrip_whitened_error_when_well_conditioned(cov: npt.NDArray[np.float64]) -> None:
    # |partial correlation| <= tanh(1.5) = 0.905: every direction's variance within 18 %. The worst case
    # is at the domain's corners (all three |z| = 1.5, half a quantisation step off the grid), where the
    # three correlations compound: test_covariance_whitened_error_at_the_corners below.
    p = CoopPacket(0, 5, 0.0, (TeammateReport(1, True, 3, PoseChange(0.0, 0.0, 0.0, cov)),))
    out = decode(encode(p, 2), 2).teammates[0].since_contact.cov
    assert whitened_log_error(cov, out) <= 0.18


def test_covariance_whitened_error_at_the_corners() -> None:
    """Every sign pattern of three partial correlations at |z| = 1.5 - offset, offsets across one step."""
    rng = np.random.default_rng(2)
    worst = 0.0
    for signs in itertools.product((-1.0, 1.0), repeat=3):
        for off in np.linspace(0.0, pc.Z_RES, 9):
            for _ in range(12):
                sig = (
                    math.exp(rng.uniform(math.log(1e-2), math.log(1e4))),
                    math.exp(rng.uniform(math.log(1e-2), math.log(1e4))),
                    math.exp(rng.uniform(math.log(1e-4), 0.0)),
                )
                cov = cov_from(sig, tuple(sg * (1.5 - off) for sg in signs))
                p = CoopPacket(0, 5, 0.0, (TeammateReport(1, True, 3, PoseChange(0.0, 0.0, 0.0, cov)),))
                out = decode(encode(p, 2), 2).teammates[0].since_contact.cov
                worst = max(worst, whitened_log_error(cov, out))
    assert 0.1 < worst <= 0.18  # the corners are where the error is largest (0.17 measured)


def test_dead_reckoning_covariances_roundtrip_tightly() -> None:
    rng = np.random.default_rng(7)
    errs = []
    for n_steps in [*rng.integers(5, 2000, size=40).tolist(), 1, 2]:
        cov = dr_cov(int(n_steps), rng)
        p = CoopPacket(0, 5, 0.0, (TeammateReport(1, True, 3, PoseChange(1.0, 2.0, 0.1, cov)),))
        out = decode(encode(p, 2), 2).teammates[0].since_contact.cov
        assert_spd(out)
        errs.append(whitened_log_error(cov, out))
    assert max(errs) <= 0.08 and float(np.median(errs)) <= 0.03


@pytest.mark.parametrize(
    "cov",
    [
        np.zeros((3, 3)),  # a fix taken at the send time: floors apply
        np.diag([1e-12, 4.0, 0.0]),
        np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1e-4]]),  # singular (rho = 1): clamped
        np.full((3, 3), 2.0),  # rank one
        np.diag([1e5, 1e-3, math.pi]) ** 2,  # extreme but inside the bounds
    ],
)
def test_degenerate_but_psd_covariances_decode_spd(cov: npt.NDArray[np.float64]) -> None:
    p = CoopPacket(0, 5, 0.0, (TeammateReport(1, False, None, PoseChange(0.0, 0.0, 0.0, cov)),))
    assert_spd(decode(encode(p, 2), 2).teammates[0].since_contact.cov)


def test_every_covariance_code_decodes_spd() -> None:
    # The corners of the parameter box: largest spread of scales and strongest correlations.
    for sx in (pc.SIGMA_XY_MIN_M, pc.SIGMA_XY_MAX_M):
        for st_ in (pc.SIGMA_THETA_MIN_RAD, pc.SIGMA_THETA_MAX_RAD):
            for zs in np.array(np.meshgrid(*[[-pc.Z_LIMIT, 0.0, pc.Z_LIMIT]] * 3)).T.reshape(-1, 3):
                assert_spd(pc._cov_from_params(sx, pc.SIGMA_XY_MAX_M, st_, *zs))


def test_identity_pose_change_and_decoded_values() -> None:
    p = CoopPacket(
        1,
        100,
        35.2,
        (
            TeammateReport(
                0,
                True,
                98,
                PoseChange(10.0, -3.0, 0.3, np.diag([0.01, 0.04, 1e-4])),
                RangeReport(99, 432.17, PoseChange.identity()),
            ),
        ),
        FixReport(3600.4, 100.0, -200.0, 1.7, PoseChange.identity()),
    )
    q = decode(encode(p, 2), 2)
    assert q.depth_m == 35.0 and q.teammates[0].range is not None and q.teammates[0].range.range_m == 432.2
    assert q.teammates[0].since_contact.dx_m == 10.0 and q.teammates[0].since_contact.dy_m == -3.0
    ident = q.teammates[0].range.since_rx
    assert (ident.dx_m, ident.dy_m, ident.dtheta_rad) == (0.0, 0.0, 0.0)
    assert np.allclose(np.diag(ident.cov), [1e-6, 1e-6, 1e-10], rtol=0.02)
    assert ident.cov[0, 1] == 0.0  # zero correlation is exactly representable
    assert q == decode(encode(q, 2), 2)


# --- sizes -------------------------------------------------------------------------------------------


def worst_case(n: int, *, with_fix: bool, slot: int = SLOT_MAX) -> CoopPacket:
    big = PoseChange(-2499.98, 2499.98, 3.1, np.diag([1e4, 1e3, 0.5]) ** 2)
    sender = n - 1
    mates = tuple(
        TeammateReport(v, True, slot - 1 - v, big, RangeReport(slot - 1, pc.RANGE_MAX_M, big))
        for v in range(n)
        if v != sender
    )
    fix = FixReport(pc.FIX_TIME_MAX_S, -11999.9, 11999.9, 99.0, big) if with_fix else None
    return CoopPacket(sender, slot, pc.DEPTH_MAX_M, mates, fix)


BOUNDS = {2: (40, 64), 3: (None, None), 4: (192, 192), 8: (512, 512)}


@pytest.mark.parametrize("n", [2, 3, 4, 8])
def test_worst_case_sizes_fit_the_modem_frames(n: int) -> None:
    no_fix = len(encode(worst_case(n, with_fix=False), n))
    fix = len(encode(worst_case(n, with_fix=True), n))
    assert no_fix == max_packet_bytes(n, with_fix=False)
    assert fix == max_packet_bytes(n)
    lo, hi = BOUNDS[n]
    if lo is not None and hi is not None:
        assert no_fix <= lo and fix <= hi
    # Exact figures of docs/packet_budget.md.
    assert (no_fix, fix) == {2: (40, 61), 3: (73, 94), 4: (106, 127), 8: (238, 259)}[n]


def test_size_is_linear_in_team_size() -> None:
    bits = {n: pc.schema(n).max_bits() for n in range(2, 33)}
    per_mate = 1 + 17 + 106 + 1 + 16 + 17 + 106
    for n in range(3, 33):
        sender_bits = (n - 1).bit_length() - (n - 2).bit_length()
        assert bits[n] - bits[n - 1] == per_mate + sender_bits


def test_size_does_not_grow_with_time_or_losses() -> None:
    n = 4
    early = worst_case(n, with_fix=True, slot=10)
    late = worst_case(n, with_fix=True, slot=SLOT_MAX)
    # A teammate that has confirmed nothing for the whole mission: same factor, same size.
    stale = CoopPacket(
        late.sender,
        late.slot,
        late.depth_m,
        tuple(TeammateReport(t.vehicle, False, 0, t.since_contact, t.range) for t in late.teammates),
        late.fix,
    )
    assert len(encode(early, n)) == len(encode(late, n)) == len(encode(stale, n))


# --- refusals at encode ------------------------------------------------------------------------------


def base_packet(**changes: Any) -> CoopPacket:
    pcv = PoseChange(1.0, 2.0, 0.1, np.diag([0.04, 0.04, 1e-4]))
    mate = TeammateReport(1, True, 8, pcv, RangeReport(9, 300.0, pcv))
    fields: dict[str, Any] = {"sender": 0, "slot": 10, "depth_m": 20.0, "teammates": (mate,), "fix": None}
    fields.update(changes)
    return CoopPacket(**fields)


def mate_with(**changes: Any) -> tuple[TeammateReport, ...]:
    return (dataclasses.replace(base_packet().teammates[0], **changes),)


def pose(dx: float = 1.0, cov: Any = None, dth: float = 0.1) -> PoseChange:
    return PoseChange(dx, 2.0, dth, np.diag([0.04, 0.04, 1e-4]) if cov is None else cov)


@pytest.mark.parametrize(
    ("packet", "message"),
    [
        (
            base_packet(teammates=mate_with(since_contact=pose(3000.0))),
            "teammates[0].since_contact.dx_m: 3000.0 is outside [-2500, 2500]",
        ),
        (
            base_packet(teammates=mate_with(since_contact=pose(math.nan))),
            "teammates[0].since_contact.dx_m: is NaN",
        ),
        (
            base_packet(teammates=mate_with(since_contact=pose(dth=math.inf))),
            "teammates[0].since_contact.dtheta_rad: is infinite",
        ),
        (base_packet(slot=SLOT_MAX + 1), "slot: 65536 is outside [0, 65535]"),
        (base_packet(sender=2), "teammates: must report vehicles [0, 1] in ascending order, got [1]"),
        (base_packet(depth_m=-20.0), "depth_m: -20.0 is outside [-10, 6000]"),
        (
            base_packet(teammates=mate_with(contact_slot=10)),
            "teammates[0].contact_slot: 10 must be an earlier slot than the packet's slot 10",
        ),
        (
            base_packet(teammates=mate_with(range=RangeReport(9, -1.0, pose()))),
            "teammates[0].range.range_m: -1.0 is outside [0, 12000]",
        ),
        (
            base_packet(teammates=mate_with(range=RangeReport(9, math.nan, pose()))),
            "teammates[0].range.range_m: is NaN",
        ),
        (
            base_packet(teammates=mate_with(range=RangeReport(12, 5.0, pose()))),
            "teammates[0].range.their_slot: 12 must be an earlier slot",
        ),
        (base_packet(teammates=mate_with(ack=1)), "teammates[0].ack: expected a bool, got int 1"),
        (
            base_packet(teammates=mate_with(since_contact=pose(cov=np.diag([1.0, -1.0, 1.0])))),
            "teammates[0].since_contact.cov: has a negative variance",
        ),
        (
            base_packet(
                teammates=mate_with(since_contact=pose(cov=np.array([[1, 2, 0], [2, 1, 0], [0, 0, 1.0]])))
            ),
            "teammates[0].since_contact.cov: is not positive semi-definite",
        ),
        (
            base_packet(
                teammates=mate_with(since_contact=pose(cov=np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1.0]])))
            ),
            "teammates[0].since_contact.cov: is not symmetric",
        ),
        (
            base_packet(teammates=mate_with(since_contact=pose(cov=np.eye(2)))),
            "teammates[0].since_contact.cov: must have shape (3, 3), got (2, 2)",
        ),
        (
            base_packet(teammates=mate_with(since_contact=pose(cov=np.diag([1e11, 1.0, 1.0])))),
            "teammates[0].since_contact.sigma_x_m: 316227.7660168379 is outside [0.001, 100000]",
        ),
        (
            base_packet(fix=FixReport(-1.0, 0.0, 0.0, 1.7, pose())),
            "fix.fix_time_s: -1.0 is outside [0, 131071]",
        ),
        (base_packet(fix=FixReport(1, 0.0, 0.0, 0.0, pose())), "fix.sigma_m: 0.0 is outside [0.01, 100]"),
        (
            base_packet(fix=FixReport(1, 13000.0, 0.0, 1.0, pose())),
            "fix.east_m: 13000.0 is outside [-12000, 12000]",
        ),
    ],
)
def test_out_of_bounds_values_are_refused_with_one_line(packet: CoopPacket, message: str) -> None:
    with pytest.raises(EncodeError) as exc:
        encode(packet, 2)
    assert str(exc.value).startswith(message), str(exc.value)
    assert "\n" not in str(exc.value)
    assert isinstance(exc.value, FleetError)


def test_bad_team_size_is_a_config_error() -> None:
    for n in (0, 33, 2.0):
        with pytest.raises(ConfigError):
            encode(base_packet(), n)  # type: ignore[arg-type]
        with pytest.raises(ConfigError):
            decode(b"\x00" * 40, n)  # type: ignore[arg-type]


# --- refusals at decode ------------------------------------------------------------------------------


def with_crc(body: bytes, n: int) -> bytes:
    return body + binascii.crc_hqx(body, binascii.crc_hqx(bytes((n,)), 0xFFFF)).to_bytes(2, "big")


def reason(data: Any, n: int = 2) -> str:
    with pytest.raises(DecodeError) as exc:
        decode(data, n)
    return exc.value.reason


def test_decode_rejections_by_reason() -> None:
    wire = encode(base_packet(), 2)
    assert decode(wire, 2) == decode(bytearray(wire), 2) == decode(memoryview(wire), 2)
    assert reason(wire[:-1]) == "crc"
    assert reason(wire[:5]) == "truncated"
    assert reason(b"") == "truncated"
    assert reason(wire + b"\x00" * 40) == "trailing"
    assert reason(wire[:-1] + bytes([wire[-1] ^ 1])) == "crc"
    assert reason("not bytes") == "not_bytes"
    assert reason(None) == "not_bytes"
    # Another version with a valid CRC.
    body = bytes([(wire[0] & 0x0F) | ((PACKET_VERSION + 1) << 4)]) + wire[1:-2]
    assert reason(with_crc(body, 2)) == "version"
    # A packet of a 3-vehicle team read as a 2-vehicle one.
    three = base_packet(teammates=(*mate_with(), TeammateReport(2, False, None, pose())))
    assert reason(encode(three, 3), 2) in {"crc", "trailing"}


def test_semantically_inconsistent_body_with_valid_crc_is_rejected() -> None:
    d = pc._packet_to_dict(base_packet(), 2)
    d["teammates"][0]["contact_slot"] = 10  # not before the packet's own slot
    assert reason(with_crc(pc.schema(2).encode(d), 2)) == "inconsistent"
    d = pc._packet_to_dict(base_packet(), 2)
    d["teammates"][0]["range"]["their_slot"] = 11
    assert reason(with_crc(pc.schema(2).encode(d), 2)) == "inconsistent"


def test_packet_decoder_counts_or_raises() -> None:
    wire = encode(base_packet(), 2)
    lenient = PacketDecoder(2, strict=False)
    assert lenient.decode(wire) == decode(wire, 2)
    assert lenient.decode(wire[:-1]) is None
    assert lenient.decode(b"\x01") is None
    assert lenient.decode(b"\x01") is None
    assert lenient.accepted == 1
    assert lenient.rejections.as_dict() == {"crc": 1, "truncated": 2}
    strict = PacketDecoder(2, strict=True)
    with pytest.raises(DecodeError) as exc:
        strict.decode(wire[:-1])
    assert exc.value.reason == "crc"
    shared = RejectionCounter("agent", strict=False)
    PacketDecoder(2, rejections=shared).decode(b"")
    assert shared.total == 1


# --- fuzzing -----------------------------------------------------------------------------------------


def random_packet(n: int, rng: np.random.Generator) -> CoopPacket:
    def pcv() -> PoseChange:
        sig = np.exp(rng.uniform(np.log([1e-3, 1e-3, 1e-5]), np.log([1e5, 1e5, math.pi])))
        z = rng.uniform(-5, 5, 3)
        dx, dy = rng.uniform(-2500, 2500, 2).tolist()
        return PoseChange(
            dx,
            dy,
            float(rng.uniform(-math.pi, math.pi)),
            cov_from((sig[0], sig[1], sig[2]), (z[0], z[1], z[2])),
        )

    sender = int(rng.integers(n))
    slot = int(rng.integers(1, SLOT_MAX + 1))
    mates = []
    for v in range(n):
        if v != sender:
            contact = None if rng.random() < 0.2 else int(rng.integers(slot))
            rr = (
                None
                if rng.random() < 0.2
                else RangeReport(int(rng.integers(slot)), float(rng.uniform(0, 12000)), pcv())
            )
            mates.append(TeammateReport(v, bool(rng.random() < 0.5), contact, pcv(), rr))
    east, north = rng.uniform(-12000, 12000, 2).tolist()
    fix = None if rng.random() < 0.5 else FixReport(float(rng.uniform(0, 1e5)), east, north, 1.7, pcv())
    return CoopPacket(sender, slot, float(rng.uniform(-10, 6000)), tuple(mates), fix)


def try_decode(data: bytes, n: int) -> bool:
    """True when ``data`` decodes; DecodeError is the only exception allowed."""
    try:
        decode(data, n)
    except DecodeError:
        return False
    return True


TEAMS = (2, 3, 4, 8)


def test_fuzz_bit_flips_never_decode_except_crc_collisions() -> None:
    rng = np.random.default_rng(2024)
    pool = [(n, encode(random_packet(n, rng), n)) for n in TEAMS for _ in range(25)]
    accepted = 0
    for _ in range(20_000):
        n, wire = pool[int(rng.integers(len(pool)))]
        bits = int.from_bytes(wire, "big")
        for b in rng.choice(8 * len(wire), size=int(rng.integers(1, 9)), replace=False):
            bits ^= 1 << int(b)
        accepted += try_decode(bits.to_bytes(len(wire), "big"), n)
    # CRC-16/CCITT catches every odd number of flipped bits and every burst up to 16 bits; the rest
    # slip through with probability 2^-16, so about 0.2 of 20000 are expected.
    assert accepted <= 3


def test_fuzz_random_truncated_and_extended_packets() -> None:
    rng = np.random.default_rng(99)
    pool = [(n, encode(random_packet(n, rng), n)) for n in TEAMS for _ in range(25)]
    accepted = 0
    for _ in range(5_000):
        n = TEAMS[int(rng.integers(len(TEAMS)))]
        accepted += try_decode(rng.bytes(int(rng.integers(0, 300))), n)
    for _ in range(5_000):
        n, wire = pool[int(rng.integers(len(pool)))]
        accepted += try_decode(wire[: int(rng.integers(0, len(wire)))], n)
    for _ in range(5_000):
        n, wire = pool[int(rng.integers(len(pool)))]
        accepted += try_decode(wire + rng.bytes(int(rng.integers(1, 40))), n)
    assert accepted <= 3


def test_fuzz_random_bodies_with_valid_crc_decode_or_raise_decode_error() -> None:
    # Past the CRC: the schema's own validation is all that stands between garbage and the estimator.
    rng = np.random.default_rng(5)
    outcomes: dict[str, int] = {}
    for _ in range(20_000):
        n = TEAMS[int(rng.integers(len(TEAMS)))]
        s = pc.schema(n)
        size = int(rng.integers(s.min_bytes(), s.max_bytes() + 1))
        body = bytearray(rng.bytes(size))
        body[0] = (body[0] & 0x0F) | (PACKET_VERSION << 4)
        try:
            p = decode(with_crc(bytes(body), n), n)
        except DecodeError as exc:
            outcomes[exc.reason] = outcomes.get(exc.reason, 0) + 1
            continue
        outcomes["decoded"] = outcomes.get("decoded", 0) + 1
        for t in p.teammates:
            assert_spd(t.since_contact.cov)
        assert encode(p, n) == with_crc(bytes(body), n)  # accepted bytes are canonical
    assert sum(outcomes.values()) == 20_000
    assert {"out_of_range", "inconsistent"} <= set(outcomes)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.sampled_from(TEAMS))
def test_hypothesis_random_bytes(data: bytes, n: int) -> None:
    try_decode(data, n)
    assert PacketDecoder(n, strict=False).decode(data) is None or try_decode(data, n)
