"""The WHOI Micro-Modem rate table, airtime and framing, and the acoustic ranging helpers.

Frame layout per rate (frames × bytes per frame) is the one of Goby's Micro-Modem driver
(``PACKET_FRAME_COUNT = {1, 3, 3, 2, 2, 8}``, ``PACKET_SIZE = {32, 64, 64, 256, 256, 256}``; DESIGN.md,
reference numbers). The bit rates are nominal figures for the Micro-Modem's packet types, approximate
and not taken from a vendor table: rate 0 FH-FSK 80 bit/s; PSK rate 1 ~520, rate 2 ~1300, rate 3 ~1300,
rate 4 ~2600 and rate 5 ~5400 bit/s. They only set airtime (and so TDMA fit and collision windows); the
frame sizes, which cap what a packet can carry, are exact.

Positions are ``(east_m, north_m, depth_m)`` in the local survey frame, depth positive down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

__all__ = [
    "MODEM_RATES",
    "ModemRate",
    "airtime_s",
    "distance_3d_m",
    "frame_count",
    "modem_rate",
    "owtt_range_m",
    "project_range_2d",
    "split_frames",
    "time_of_flight_s",
]

Position = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True, slots=True)
class ModemRate:
    """One Micro-Modem packet type.

    Attributes:
        rate: The modem's rate number, 0 to 5.
        modulation: ``"FSK"`` (rate 0) or ``"PSK"``.
        frames: Frames per packet at most.
        frame_bytes: Bytes per frame.
        bitrate_bps: Nominal data rate in bit/s (approximate, see the module docstring).
    """

    rate: int
    modulation: Literal["FSK", "PSK"]
    frames: int
    frame_bytes: int
    bitrate_bps: float

    @property
    def max_bytes(self) -> int:
        """The largest payload this rate carries, in bytes."""
        return self.frames * self.frame_bytes


MODEM_RATES: Final[tuple[ModemRate, ...]] = (
    ModemRate(rate=0, modulation="FSK", frames=1, frame_bytes=32, bitrate_bps=80.0),
    ModemRate(rate=1, modulation="PSK", frames=3, frame_bytes=64, bitrate_bps=520.0),
    ModemRate(rate=2, modulation="PSK", frames=3, frame_bytes=64, bitrate_bps=1300.0),
    ModemRate(rate=3, modulation="PSK", frames=2, frame_bytes=256, bitrate_bps=1300.0),
    ModemRate(rate=4, modulation="PSK", frames=2, frame_bytes=256, bitrate_bps=2600.0),
    ModemRate(rate=5, modulation="PSK", frames=8, frame_bytes=256, bitrate_bps=5400.0),
)


def modem_rate(rate: int) -> ModemRate:
    """The table entry of a rate number.

    Raises:
        ValueError: The rate is not 0 to 5.
    """
    if isinstance(rate, bool) or not isinstance(rate, int) or not 0 <= rate < len(MODEM_RATES):
        raise ValueError(f"modem rate must be an integer in [0, {len(MODEM_RATES) - 1}], got {rate!r}")
    return MODEM_RATES[rate]


def frame_count(rate: int, n_bytes: int) -> int:
    """Frames a payload of ``n_bytes`` occupies at ``rate`` (at least 1; may exceed the rate's maximum)."""
    fb = modem_rate(rate).frame_bytes
    return max(1, -(-n_bytes // fb))


def split_frames(payload: bytes, rate: int) -> tuple[bytes, ...]:
    """Split a payload into the rate's frames, in order; the last frame may be short.

    Raises:
        ValueError: The payload does not fit the rate (it is never truncated).
    """
    mr = modem_rate(rate)
    if len(payload) > mr.max_bytes:
        raise ValueError(f"{len(payload)} B does not fit rate {rate} ({mr.frames} × {mr.frame_bytes} B)")
    fb = mr.frame_bytes
    n = frame_count(rate, len(payload))
    return tuple(payload[i * fb : (i + 1) * fb] for i in range(n))


def airtime_s(rate: int, n_bytes: int, *, overhead_s: float) -> float:
    """Time on the water of a packet, in s: ``overhead_s + 8 n_bytes / bitrate``.

    The receiver computes the same value from the rate and size it decoded, which is what lets it turn
    the arrival time into a one-way-travel-time range. Only payload bits count (frames are not padded).

    Args:
        rate: Modem rate, 0 to 5.
        n_bytes: Payload size in bytes.
        overhead_s: Fixed preamble / detection / probe time per packet, in s.
    """
    return overhead_s + 8.0 * n_bytes / modem_rate(rate).bitrate_bps


def distance_3d_m(a: Sequence[float], b: Sequence[float]) -> float:
    """Euclidean distance between two ``(east_m, north_m, depth_m)`` positions, in m."""
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def time_of_flight_s(a: Sequence[float], b: Sequence[float], *, sound_speed_mps: float) -> float:
    """Straight-ray acoustic travel time between two positions, in s (iso-velocity water)."""
    return distance_3d_m(a, b) / sound_speed_mps


def owtt_range_m(
    *, send_time_s: float, arrival_time_s: float, airtime_s: float, sound_speed_mps: float
) -> float:
    """One-way-travel-time range in m from synchronised clocks: ``c (arrival - send - airtime)``.

    ``arrival_time_s`` is the end of reception; may be slightly negative for vehicles very close
    together, since the timing noise is not clipped (keeps the range unbiased).
    """
    return sound_speed_mps * (arrival_time_s - send_time_s - airtime_s)


def project_range_2d(range_3d_m: float, depth_a_m: float, depth_b_m: float) -> float:
    """Horizontal range from a slant range and both depths, in m (paper eq. 51).

    ``sqrt(r3² - (da - db)²)``, clamped at 0 when noise makes the slant range shorter than the depth
    difference.
    """
    dz = depth_a_m - depth_b_m
    return math.sqrt(max(0.0, range_3d_m * range_3d_m - dz * dz))
