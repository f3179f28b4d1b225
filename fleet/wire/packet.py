"""The cooperative acoustic packet (DESIGN.md method item 3) and its bit-packed codec.

A vehicle broadcasts one :class:`CoopPacket` at the start of each of its TDMA slots. It carries only raw
own measurements (never fused estimates):

* header: format version, sender id, the TDMA **slot index** of this transmission and the sender's depth;
* per teammate (every other vehicle, ascending id): an ack bit (I received your most recent packet), the
  change in pose from the **outgoing contact point** (my pose at my transmission you last confirmed, or my
  mission start pose when you never confirmed one) to now, and, when I have received one of your packets,
  the 2-D range I measured from it with the change in pose from my pose at its reception to now;
* optionally my latest GPS fix (time, position, sigma) with the change in pose from the fix to now.

Every change in pose of one packet ends at the same pose (the sender's pose at this slot) and all are
composed from the sender's one dead-reckoning chain, so they are *not* independent: a receiver orders
their start poses in time and turns them into a chain of non-overlapping segments with the subtraction
property (paper eq. 45) before adding any of them, and never adds two overlapping ones.

Time. All vehicles share a TDMA slot clock (synchronised clocks, as one-way-travel-time ranging needs) and
transmit at the start of their slot, so the slot index *is* the send time: ``send_time_s = epoch_s +
slot * slot_s``, exact, in 16 bits, where a 1 ms timestamp would give 1.5 m range steps and a 0.1 ms one
would need 30 bits for 24 h. It also names the transmission: ``(sender, slot)`` is unique, so contact
points and range references are slot indices. 16 bits last 24 h for any slot of 1.32 s or longer (a
32-byte rate-0 frame alone takes 3.2 s on the water).

Wire format: the body, packed by :mod:`fleet.wire.bitpack` MSB first and zero-padded to a whole byte, then a
CRC-16/CCITT-FALSE (``binascii.crc_hqx``, initial value 0xFFFF) over one byte holding the team size N
followed by the body, big-endian. Seeding with N makes a packet of a team of another size fail the check.
The exact bit budget per field and per N is in ``docs/packet_budget.md``.

Changes in pose follow :class:`vehicle_agent.beliefs.Odometry`: translation in the body frame of the
earlier pose (x forward, y left), yaw change, and a (3, 3) covariance in GTSAM Pose2 tangent order. The
covariance travels as three log-scaled standard deviations and three partial correlations in Fisher-z
(``rho_xy``, ``rho_xtheta``, ``rho_ytheta|x``), which decode to a symmetric positive definite matrix
for every bit pattern.
"""

from __future__ import annotations

import binascii
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from fleet.errors import ConfigError
from fleet.rejections import RejectionCounter
from fleet.wire.bitpack import (
    Angle,
    Bool,
    DecodeError,
    EncodeError,
    Fixed,
    Int,
    LogFixed,
    Optional,
    Repeated,
    Schema,
    Struct,
)

__all__ = [
    "MAX_VEHICLES",
    "PACKET_VERSION",
    "SLOT_MAX",
    "CoopPacket",
    "DecodeError",
    "EncodeError",
    "FixReport",
    "PacketDecoder",
    "PoseChange",
    "RangeReport",
    "TeammateReport",
    "decode",
    "encode",
    "max_packet_bytes",
    "min_packet_bytes",
    "schema",
]

PACKET_VERSION: Final = 1
MAX_VEHICLES: Final = 32
SLOT_MAX: Final = (1 << 16) - 1

# Declared bounds and precision (reasons in docs/packet_budget.md).
DXY_LIMIT_M: Final = 2500.0
DXY_RES_M: Final = 0.02
DTHETA_BITS: Final = 13
SIGMA_XY_MIN_M: Final = 1e-3
SIGMA_XY_MAX_M: Final = 1e5
SIGMA_THETA_MIN_RAD: Final = 1e-5
SIGMA_THETA_MAX_RAD: Final = math.pi
SIGMA_BITS: Final = 10
Z_LIMIT: Final = 5.1  # Fisher z of a partial correlation; tanh(5.1) = 0.99993
Z_RES: Final = 0.02
DEPTH_MIN_M: Final = -10.0
DEPTH_MAX_M: Final = 6000.0
DEPTH_RES_M: Final = 0.5
RANGE_MAX_M: Final = 12000.0
RANGE_RES_M: Final = 0.1
EN_LIMIT_M: Final = 12000.0
EN_RES_M: Final = 0.1
GPS_SIGMA_MIN_M: Final = 0.01
GPS_SIGMA_MAX_M: Final = 100.0
GPS_SIGMA_BITS: Final = 8
FIX_TIME_MAX_S: Final = float((1 << 17) - 1)  # 36.4 h at 1 s

_RHO_MAX: Final = math.tanh(Z_LIMIT)


@dataclass(frozen=True, slots=True, eq=False)
class PoseChange:
    """Change in pose from an earlier pose of the sender to a later one (a Pose2 between factor).

    Attributes:
        dx_m, dy_m: translation in the body frame of the earlier pose (x forward, y left), in m.
        dtheta_rad: change of yaw, in rad (wrapped to [-pi, pi) on the wire).
        cov: (3, 3) covariance over (dx, dy, dtheta), GTSAM Pose2 tangent order; symmetric positive
            semi-definite. Standard deviations below 1 mm / 1e-5 rad are raised to that floor on the wire.
    """

    dx_m: float
    dy_m: float
    dtheta_rad: float
    cov: npt.NDArray[np.float64]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PoseChange):
            return NotImplemented
        return (
            self.dx_m == other.dx_m
            and self.dy_m == other.dy_m
            and self.dtheta_rad == other.dtheta_rad
            and bool(np.array_equal(self.cov, other.cov))
        )

    __hash__ = None  # type: ignore[assignment]

    @staticmethod
    def identity() -> PoseChange:
        """No motion, no uncertainty (for a fix taken at the send time)."""
        return PoseChange(0.0, 0.0, 0.0, np.zeros((3, 3)))


@dataclass(frozen=True, slots=True)
class RangeReport:
    """A range I measured from one of a teammate's transmissions (its incoming contact point).

    Attributes:
        their_slot: slot index of the teammate's transmission I received (identifies it).
        range_m: horizontal range (paper eq. 51, both depths) between the teammate's pose at that
            transmission and my pose at its reception, in m.
        since_rx: change in pose from my pose at that reception to my pose now (this packet's slot).
    """

    their_slot: int
    range_m: float
    since_rx: PoseChange


@dataclass(frozen=True, slots=True)
class TeammateReport:
    """What the packet carries for one teammate.

    Attributes:
        vehicle: the teammate's id (implied on the wire by the order).
        ack: I received the teammate's most recent transmission.
        contact_slot: my earlier transmission this teammate confirmed (outgoing contact point), by its
            slot index; ``None`` means my mission start pose.
        since_contact: change in pose from that contact point to now.
        range: the range from this teammate at my incoming contact point, if I ever received from it.
    """

    vehicle: int
    ack: bool
    contact_slot: int | None
    since_contact: PoseChange
    range: RangeReport | None = None


@dataclass(frozen=True, slots=True)
class FixReport:
    """My latest GPS fix and the change in pose from it to now.

    Attributes:
        fix_time_s: mission time of the fix (same epoch as the slot clock), sent rounded to 1 s. It orders
            the fix pose among my other communication poses, and ``(sender, fix_time_s)`` names the fix,
            so that a fix repeated in later packets is used once.
        east_m, north_m: fix in the local frame, in m.
        sigma_m: isotropic standard deviation per axis, in m.
        since_fix: change in pose from my pose at the fix to now.
    """

    fix_time_s: float
    east_m: float
    north_m: float
    sigma_m: float
    since_fix: PoseChange


@dataclass(frozen=True, slots=True)
class CoopPacket:
    """One cooperative acoustic transmission (format :data:`PACKET_VERSION`).

    Attributes:
        sender: sender's vehicle id, 0 to N-1.
        slot: TDMA slot index of this transmission; the send time is the start of that slot.
        depth_m: sender's depth at the send time, positive down (for the receivers' eq. 51 projection).
        teammates: one report per other vehicle, in ascending vehicle id.
        fix: latest GPS fix, if any.
    """

    sender: int
    slot: int
    depth_m: float
    teammates: tuple[TeammateReport, ...]
    fix: FixReport | None = None


# --- schema ------------------------------------------------------------------------------------------


def _pose_change_fields(name: str) -> Struct:
    sigma_xy = (SIGMA_XY_MIN_M, SIGMA_XY_MAX_M, SIGMA_BITS)
    return Struct(
        name,
        [
            Fixed("dx_m", -DXY_LIMIT_M, DXY_LIMIT_M, DXY_RES_M),
            Fixed("dy_m", -DXY_LIMIT_M, DXY_LIMIT_M, DXY_RES_M),
            Angle("dtheta_rad", DTHETA_BITS),
            LogFixed("sigma_x_m", *sigma_xy),
            LogFixed("sigma_y_m", *sigma_xy),
            LogFixed("sigma_theta_rad", SIGMA_THETA_MIN_RAD, SIGMA_THETA_MAX_RAD, SIGMA_BITS),
            Fixed("z_xy", -Z_LIMIT, Z_LIMIT, Z_RES),
            Fixed("z_xtheta", -Z_LIMIT, Z_LIMIT, Z_RES),
            Fixed("z_ytheta_x", -Z_LIMIT, Z_LIMIT, Z_RES),
        ],
    )


@lru_cache(maxsize=MAX_VEHICLES)
def _schema(n_vehicles: int) -> Schema:
    teammate = Struct(
        "teammates",
        [
            Bool("ack"),
            Optional(Int("contact_slot", 0, SLOT_MAX)),
            _pose_change_fields("since_contact"),
            Optional(
                Struct(
                    "range",
                    [
                        Int("their_slot", 0, SLOT_MAX),
                        Fixed("range_m", 0.0, RANGE_MAX_M, RANGE_RES_M),
                        _pose_change_fields("since_rx"),
                    ],
                )
            ),
        ],
    )
    fix = Struct(
        "fix",
        [
            Fixed("fix_time_s", 0.0, FIX_TIME_MAX_S, 1.0),
            Fixed("east_m", -EN_LIMIT_M, EN_LIMIT_M, EN_RES_M),
            Fixed("north_m", -EN_LIMIT_M, EN_LIMIT_M, EN_RES_M),
            LogFixed("sigma_m", GPS_SIGMA_MIN_M, GPS_SIGMA_MAX_M, GPS_SIGMA_BITS),
            _pose_change_fields("since_fix"),
        ],
    )
    return Schema(
        Struct(
            "",
            [
                Int("version", 0, 15),  # first 4 bits of the body, so the version is read before the rest
                Int("sender", 0, n_vehicles - 1),
                Int("slot", 0, SLOT_MAX),
                Fixed("depth_m", DEPTH_MIN_M, DEPTH_MAX_M, DEPTH_RES_M),
                Repeated(teammate, n_vehicles - 1, n_vehicles - 1),
                Optional(fix),
            ],
        )
    )


def _check_n(n_vehicles: int) -> None:
    if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, int) or not 1 <= n_vehicles <= MAX_VEHICLES:
        raise ConfigError(f"n_vehicles must be an integer in [1, {MAX_VEHICLES}], got {n_vehicles!r}")


def schema(n_vehicles: int) -> Schema:
    """The body schema for a team of ``n_vehicles`` (without the CRC)."""
    _check_n(n_vehicles)
    return _schema(n_vehicles)


def max_packet_bytes(n_vehicles: int, *, with_fix: bool = True) -> int:
    """Largest encoded packet for a team of ``n_vehicles``, CRC included, in bytes."""
    s = schema(n_vehicles)
    bits = s.max_bits()
    if not with_fix:
        bits -= s.root.fields[-1].max_bits() - 1
    return -(-bits // 8) + 2


def min_packet_bytes(n_vehicles: int) -> int:
    """Smallest encoded packet for a team of ``n_vehicles``, CRC included, in bytes."""
    return schema(n_vehicles).min_bytes() + 2


@lru_cache(maxsize=MAX_VEHICLES)
def _crc_seed(n_vehicles: int) -> int:
    return binascii.crc_hqx(bytes((n_vehicles,)), 0xFFFF)


# --- covariance <-> wire parameters ------------------------------------------------------------------


def _cov_params(cov: Any, path: str) -> tuple[float, float, float, float, float, float]:
    """(sigma_x, sigma_y, sigma_theta, z_xy, z_xtheta, z_ytheta|x) of a (3, 3) covariance."""
    try:
        c = np.asarray(cov, dtype=np.float64)
    except (TypeError, ValueError):
        raise EncodeError("is not a (3, 3) array of numbers", path) from None
    if c.shape != (3, 3):
        raise EncodeError(f"must have shape (3, 3), got {c.shape}", path)
    (a, b, d), (b2, e, f), (d2, f2, g) = rows = c.tolist()
    if not all(map(math.isfinite, rows[0] + rows[1] + rows[2])):
        raise EncodeError("has NaN or infinite entries", path)
    tol = 1e-8 * max(abs(a), abs(e), abs(g), 1e-300)
    if abs(b - b2) > tol or abs(d - d2) > tol or abs(f - f2) > tol:
        raise EncodeError("is not symmetric", path)
    if a < 0 or e < 0 or g < 0:
        raise EncodeError("has a negative variance", path)
    sx, sy, st = math.sqrt(a), math.sqrt(e), math.sqrt(g)
    n_xy, n_xt, n_yt = sx * sy, sx * st, sy * st
    r_xy = b / n_xy if n_xy > 0 else 0.0
    r_xt = d / n_xt if n_xt > 0 else 0.0
    r_yt = f / n_yt if n_yt > 0 else 0.0
    den = (1.0 - r_xy * r_xy) * (1.0 - r_xt * r_xt)
    p_yt = (r_yt - r_xy * r_xt) / math.sqrt(den) if den > 0 else 0.0
    if max(abs(r_xy), abs(r_xt), abs(p_yt)) > 1.0 + 1e-6:
        raise EncodeError("is not positive semi-definite", path)

    # Partial correlations beyond +-tanh(Z_LIMIT) (|rho| > 0.99993) are a numerical degeneracy, not
    # information: they are clamped, which is the regularisation a receiver would otherwise have to apply.
    def z(r: float) -> float:
        return math.atanh(max(-_RHO_MAX, min(_RHO_MAX, r)))

    return (
        max(sx, SIGMA_XY_MIN_M),
        max(sy, SIGMA_XY_MIN_M),
        max(st, SIGMA_THETA_MIN_RAD),
        max(-Z_LIMIT, min(Z_LIMIT, z(r_xy))),
        max(-Z_LIMIT, min(Z_LIMIT, z(r_xt))),
        max(-Z_LIMIT, min(Z_LIMIT, z(p_yt))),
    )


def _cov_from_params(
    sx: float, sy: float, st: float, z_xy: float, z_xt: float, z_yt_x: float
) -> npt.NDArray[np.float64]:
    r_xy, r_xt, p = math.tanh(z_xy), math.tanh(z_xt), math.tanh(z_yt_x)
    r_yt = p * math.sqrt((1.0 - r_xy * r_xy) * (1.0 - r_xt * r_xt)) + r_xy * r_xt
    c_xy, c_xt, c_yt = sx * sy * r_xy, sx * st * r_xt, sy * st * r_yt
    return np.array([[sx * sx, c_xy, c_xt], [c_xy, sy * sy, c_yt], [c_xt, c_yt, st * st]])


def _pc_to_dict(pc: Any, path: str) -> dict[str, Any]:
    if not isinstance(pc, PoseChange):
        raise EncodeError(f"expected a PoseChange, got {type(pc).__name__}", path)
    sx, sy, st, z1, z2, z3 = _cov_params(pc.cov, f"{path}.cov")
    return {
        "dx_m": pc.dx_m,
        "dy_m": pc.dy_m,
        "dtheta_rad": pc.dtheta_rad,
        "sigma_x_m": sx,
        "sigma_y_m": sy,
        "sigma_theta_rad": st,
        "z_xy": z1,
        "z_xtheta": z2,
        "z_ytheta_x": z3,
    }


def _pc_from_dict(d: dict[str, Any]) -> PoseChange:
    cov = _cov_from_params(
        d["sigma_x_m"], d["sigma_y_m"], d["sigma_theta_rad"], d["z_xy"], d["z_xtheta"], d["z_ytheta_x"]
    )
    return PoseChange(d["dx_m"], d["dy_m"], d["dtheta_rad"], cov)


def _earlier_slot(value: Any, slot: Any, path: str) -> None:
    if isinstance(value, int) and isinstance(slot, int) and not value < slot:
        raise EncodeError(f"{value} must be an earlier slot than the packet's slot {slot}", path)


def _packet_to_dict(p: CoopPacket, n_vehicles: int) -> dict[str, Any]:
    if not isinstance(p, CoopPacket):
        raise EncodeError(f"expected a CoopPacket, got {type(p).__name__}")
    expected = [v for v in range(n_vehicles) if v != p.sender]
    got = [getattr(t, "vehicle", None) for t in p.teammates]
    if got != expected:
        raise EncodeError(f"must report vehicles {expected} in ascending order, got {got}", "teammates")
    teammates = []
    for i, t in enumerate(p.teammates):
        path = f"teammates[{i}]"
        _earlier_slot(t.contact_slot, p.slot, f"{path}.contact_slot")
        rng = None
        if t.range is not None:
            _earlier_slot(t.range.their_slot, p.slot, f"{path}.range.their_slot")
            rng = {
                "their_slot": t.range.their_slot,
                "range_m": t.range.range_m,
                "since_rx": _pc_to_dict(t.range.since_rx, f"{path}.range.since_rx"),
            }
        teammates.append(
            {
                "ack": t.ack,
                "contact_slot": t.contact_slot,
                "since_contact": _pc_to_dict(t.since_contact, f"{path}.since_contact"),
                "range": rng,
            }
        )
    fix = None
    if p.fix is not None:
        f = p.fix
        fix = {
            "fix_time_s": f.fix_time_s,
            "east_m": f.east_m,
            "north_m": f.north_m,
            "sigma_m": f.sigma_m,
            "since_fix": _pc_to_dict(f.since_fix, "fix.since_fix"),
        }
    return {
        "version": PACKET_VERSION,
        "sender": p.sender,
        "slot": p.slot,
        "depth_m": p.depth_m,
        "teammates": teammates,
        "fix": fix,
    }


def encode(packet: CoopPacket, n_vehicles: int) -> bytes:
    """Encode a packet for a team of ``n_vehicles``.

    Raises:
        EncodeError: A value is outside its declared bounds, NaN, of the wrong type, or inconsistent
            (teammates not the other vehicles in order, a contact or range slot not earlier than the
            packet's slot, a covariance that is not symmetric positive semi-definite); the one-line
            message names the field, e.g. ``teammates[0].since_contact.dx_m: 3000.0 is outside
            [-2500, 2500]``.
        ConfigError: ``n_vehicles`` is not in [1, 32].
    """
    s = schema(n_vehicles)
    body = s.encode(_packet_to_dict(packet, n_vehicles))
    return body + binascii.crc_hqx(body, _crc_seed(n_vehicles)).to_bytes(2, "big")


def decode(data: bytes | bytearray | memoryview, n_vehicles: int) -> CoopPacket:
    """Decode and validate a packet of a team of ``n_vehicles``.

    Raises:
        DecodeError: For anything wrong with ``data``; ``reason`` is one of ``not_bytes``,
            ``truncated``, ``trailing`` (too long), ``crc``, ``version``, ``out_of_range``,
            ``padding`` or ``inconsistent`` (a contact or range slot not before the packet's slot).
        ConfigError: ``n_vehicles`` is not in [1, 32].
    """
    s = schema(n_vehicles)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DecodeError(f"expected bytes, got {type(data).__name__}", "not_bytes")
    raw = bytes(data)
    n = len(raw)
    if n < s.min_bytes() + 2:
        raise DecodeError(
            f"truncated: {n} B, a packet of {n_vehicles} vehicles has at least {s.min_bytes() + 2} B",
            "truncated",
        )
    if n > s.max_bytes() + 2:
        raise DecodeError(
            f"too long: {n} B, a packet of {n_vehicles} vehicles has at most {s.max_bytes() + 2} B",
            "trailing",
        )
    body = raw[:-2]
    if binascii.crc_hqx(body, _crc_seed(n_vehicles)) != int.from_bytes(raw[-2:], "big"):
        raise DecodeError("CRC mismatch (corrupted, or from a team of another size)", "crc")
    version = body[0] >> 4
    if version != PACKET_VERSION:
        raise DecodeError(
            f"unsupported packet version {version} (this codec reads {PACKET_VERSION})", "version"
        )
    d = s.decode(body)
    sender, slot = d["sender"], d["slot"]
    others = [v for v in range(n_vehicles) if v != sender]
    teammates = []
    for vehicle, t in zip(others, d["teammates"], strict=True):
        if t["contact_slot"] is not None and not t["contact_slot"] < slot:
            raise DecodeError(f"contact slot {t['contact_slot']} is not before slot {slot}", "inconsistent")
        r = t["range"]
        rng = None
        if r is not None:
            if not r["their_slot"] < slot:
                raise DecodeError(f"range slot {r['their_slot']} is not before slot {slot}", "inconsistent")
            rng = RangeReport(r["their_slot"], r["range_m"], _pc_from_dict(r["since_rx"]))
        teammates.append(
            TeammateReport(vehicle, t["ack"], t["contact_slot"], _pc_from_dict(t["since_contact"]), rng)
        )
    f = d["fix"]
    fix = None
    if f is not None:
        fix = FixReport(
            f["fix_time_s"], f["east_m"], f["north_m"], f["sigma_m"], _pc_from_dict(f["since_fix"])
        )
    return CoopPacket(sender, slot, d["depth_m"], tuple(teammates), fix)


class PacketDecoder:
    """Decodes received packets at the agent's boundary: a bad packet is counted and dropped.

    Not thread-safe: owned by the agent's one state thread (house style 10). In strict mode (the test
    suite) the rejection raises the :class:`DecodeError` instead, as :class:`RejectionCounter` does.

    Args:
        n_vehicles: Team size N.
        rejections: Counter to record into; by default a new one for component ``packet_codec``.
        strict: Passed to a new counter (``None``: from ``FLEET_STRICT``); ignored with ``rejections``.
    """

    def __init__(
        self, n_vehicles: int, *, rejections: RejectionCounter | None = None, strict: bool | None = None
    ) -> None:
        _check_n(n_vehicles)
        self.n_vehicles = n_vehicles
        self.rejections = (
            rejections if rejections is not None else RejectionCounter("packet_codec", strict=strict)
        )
        self.accepted = 0

    def decode(self, data: bytes | bytearray | memoryview) -> CoopPacket | None:
        """The packet, or None (counted by reason) when ``data`` is not a valid packet."""
        try:
            packet = decode(data, self.n_vehicles)
        except DecodeError as exc:
            self.rejections.reject(exc.reason, str(exc), error=exc)
            return None
        self.accepted += 1
        return packet
