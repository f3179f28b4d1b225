"""The Zenoh messages of the fleet (everything except the bit-packed acoustic packet itself) and their msgpack codec.

Every message is a frozen dataclass (house style 5). On the wire::

    {"v": 1, "t": "<class name>", "d": {"<field>": <value>, ...}}

packed by msgpack. Fields are encoded by their declared type: ``str``, ``int``, ``float`` (finite),
``bool``, ``bytes``, ``X | None``, ``Literal``, ``tuple[X, ...]``, nested message dataclasses, and numpy
arrays as ``[dtype.str, shape, raw bytes]`` (C order; numeric dtypes only). Decoding checks all of it:
the set of fields (a field with a default may be missing: a message from an older sender decodes with the
default; an unknown field is refused), every type, finiteness, array dtype, size and dimensions. A bad
message raises
:class:`TelemetryDecodeError` (a :class:`~fleet.errors.RejectedInput`) with a ``reason`` slug;
:class:`MessageDecoder` counts them at a process's boundary and carries on (house style 8).

Which message goes on which key (``fleet.keys``)::

    vehicle/<v>/acoustic/tx      AcousticTx       agent -> emulator
    vehicle/<v>/acoustic/rx      AcousticRx       emulator -> receiver, at the arrival time
                                 TxReport         emulator -> sender, once per transmission
    emulator/events              PacketEvent      one per transmission and one per copy, with its fate
    emulator/faults/set          FaultCommand     operator -> emulator
    emulator/faults/applied      FaultsApplied    emulator -> everyone (and its queryable latest state)
    sim/truth/<v>                Truth            simulator -> emulator (true positions)
    vehicle/<v>/guidance         Guidance         agent -> simulator, once per keyframe
    sim/frames/<v>               SimFrame         simulator -> agent, once per keyframe
    sim/history/<v>/<first>      FrameBatch       queryable reply: the keyframes from <first> on
    emulator/clock               MissionClock     queryable reply: the shared mission clock
    vehicle/<v>/telemetry/map    MapImage         agent -> dashboard (newest wins)
    vehicle/<v>/telemetry/graph  PoseGraph
    vehicle/<v>/telemetry/plan   Plan
    vehicle/<v>/telemetry/status Status

Arrays decode as read-only views of the received bytes.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, Literal, TypeAlias, TypeVar, overload

import msgpack
import numpy as np
import numpy.typing as npt

from fleet.errors import FleetError, RejectedInput
from fleet.rejections import RejectionCounter

__all__ = [
    "CODEC_VERSION",
    "MAX_MESSAGE_BYTES",
    "MESSAGE_TYPES",
    "AcousticRx",
    "AcousticTx",
    "FaultCommand",
    "FaultSpec",
    "FaultsApplied",
    "FrameBatch",
    "GpsFix",
    "Guidance",
    "LossSpec",
    "MapImage",
    "Message",
    "MessageDecoder",
    "MissionClock",
    "PacketEvent",
    "Plan",
    "PoseGraph",
    "SimFrame",
    "Status",
    "TelemetryDecodeError",
    "TelemetryEncodeError",
    "Truth",
    "TxReport",
    "decode",
    "encode",
]

CODEC_VERSION: Final = 1
MAX_MESSAGE_BYTES: Final = 64 * 1024 * 1024
_MAX_NDIM: Final = 8
_ARRAY_KINDS: Final = frozenset("biufc")  # bool, int, uint, float, complex: never object or structured


class TelemetryDecodeError(RejectedInput):
    """Bytes that are not a valid message.

    Attributes:
        reason: ``not_bytes``, ``too_large``, ``malformed`` (not msgpack), ``envelope``, ``version``,
            ``unknown_type``, ``unexpected_type``, ``fields`` (missing or unknown), ``type`` (a value
            of the wrong type), ``non_finite`` or ``array``.
        path: Dotted path of the offending field, empty at the root.
    """

    def __init__(self, message: str, reason: str, path: str = "") -> None:
        super().__init__(f"{path}: {message}" if path else message)
        self.reason = reason
        self.path = path


class TelemetryEncodeError(FleetError):
    """A message cannot be encoded: a field of the wrong type, a NaN, an unsupported array."""


# ------------------------------------------------------------------------------------------ helpers


def _eq_with_arrays(self: Any, other: object) -> bool:
    """Field-wise equality where arrays compare by dtype, shape and values (NaN equal to NaN)."""
    if other.__class__ is not self.__class__:
        return NotImplemented
    for f in dataclasses.fields(typing.cast(Any, self)):
        a, b = getattr(self, f.name), getattr(other, f.name)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            if not (
                isinstance(a, np.ndarray)
                and isinstance(b, np.ndarray)
                and a.dtype == b.dtype
                and a.shape == b.shape
                and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
            ):
                return False
        elif a != b:
            return False
    return True


# -------------------------------------------------------------------------------- acoustic envelopes


@dataclass(frozen=True, kw_only=True, slots=True)
class AcousticTx:
    """An acoustic transmission, agent -> emulator, on the sender's ``acoustic/tx`` key.

    Attributes:
        payload: The packet (``fleet.packet_codec``), at most the rate's capacity (else refused).
        send_time_s: Mission time the sender started transmitting (its TDMA slot start), s; the emulator
            uses it, no later than when it receives the message, so that Zenoh latency does not bias
            the range. None: the time the emulator receives it.
        rate: Modem rate 0-5; None for the channel's default.
        seq: The sender's own transmission counter, echoed in the :class:`TxReport`.
    """

    payload: bytes
    send_time_s: float | None = None
    rate: int | None = None
    seq: int = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class AcousticRx:
    """One arrival, emulator -> receiver, published on the receiver's ``acoustic/rx`` key at its arrival time.

    Attributes:
        packet_id: The emulator's sequence number of the transmission.
        sender, receiver: Vehicle names.
        fate: ``delivered`` (whole payload), ``partial`` (some frames) or ``range_only`` (detected, no
            payload: the arrival still gives a range). Dropped copies are not published here.
        reason: ``frame_loss`` / ``complete_loss`` for partial / range_only, else None.
        send_time_s: Start of transmission, s, as the emulator stamped it.
        arrival_time_s: The receiver's arrival timestamp (end of reception, with timing noise), s.
        rate, n_bytes, airtime_s: Modem rate, payload size (bytes) and time on the water (s), as the
            receiver's modem reports them; ``c (arrival - send - airtime)`` is the one-way-travel-time range.
        payload: The whole payload when delivered, else None.
        frames: The frames received, in order.
        frame_mask: One flag per frame of the packet, True if received.
    """

    packet_id: int
    sender: str
    receiver: str
    fate: Literal["delivered", "partial", "range_only"]
    reason: str | None
    send_time_s: float
    arrival_time_s: float
    rate: int
    n_bytes: int
    airtime_s: float
    payload: bytes | None
    frames: tuple[bytes, ...]
    frame_mask: tuple[bool, ...]


@dataclass(frozen=True, kw_only=True, slots=True)
class TxReport:
    """The sender's modem report of one transmission, on the sender's ``acoustic/rx`` key.

    Attributes:
        seq: The :attr:`AcousticTx.seq` it answers.
        packet_id: The emulator's sequence number.
        sender: The transmitting vehicle.
        accepted: Whether the packet went on the water.
        reason: Why it was refused (``too_large``, ``outside_slot``, ``slot_overrun``, ``busy``,
            ``bad_rate``, ``unknown_sender``, ``bad_position``), None if accepted.
        send_time_s: Start of transmission as stamped, s.
        rate, n_bytes, n_frames, airtime_s: The packet on the water (rate after any fault override).
        receivers: Vehicles a copy was scheduled for.
    """

    seq: int
    packet_id: int
    sender: str
    accepted: bool
    reason: str | None
    send_time_s: float
    rate: int
    n_bytes: int
    n_frames: int
    airtime_s: float
    receivers: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True, slots=True)
class PacketEvent:
    """The fate of one transmission (``kind="tx"``) or of one copy to one receiver (``kind="rx"``).

    Attributes:
        kind: ``tx`` (fate ``accepted`` or ``refused``) or ``rx`` (``delivered``, ``partial``,
            ``range_only`` or ``dropped``).
        packet_id, sender: The transmission.
        receiver: The copy's receiver (None for ``tx``).
        fate, reason: The fate and its reason (the refusal or drop reason, ``frame_loss``,
            ``complete_loss``; None when accepted or delivered whole).
        send_time_s: Start of transmission, s.
        due_time_s: End of reception (rx), s; None for tx.
        published_s: Mission time the emulator published this event, s (``published_s - due_time_s`` is
            its scheduling lateness).
        rate, n_bytes, airtime_s: The packet.
        range_3d_true_m: True 3-D range at send time (rx), m; for the operator, never sent to agents.
    """

    kind: Literal["tx", "rx"]
    packet_id: int
    sender: str
    receiver: str | None
    fate: Literal["accepted", "refused", "delivered", "partial", "range_only", "dropped"]
    reason: str | None
    send_time_s: float
    due_time_s: float | None
    published_s: float
    rate: int
    n_bytes: int
    airtime_s: float
    range_3d_true_m: float | None = None


# ------------------------------------------------------------------------------------------- faults


@dataclass(frozen=True, kw_only=True, slots=True)
class FaultCommand:
    """An operator's fault setting (``fleet faults set|clear|show``), on ``emulator/faults/set``.

    Attributes:
        request_id: Echoed in the :class:`FaultsApplied` answer.
        action: ``set`` applies the fields given; ``clear`` removes every fault (or, with ``link``, the
            settings of that scope); ``show`` only republishes what is active.
        link: ``(a, b)``, or None for every link.
        both_ways: The link both ways (else only a -> b).
        loss_model: ``none``, ``bernoulli``, ``gilbert`` or ``field`` (see ``loss_models.loss_from``);
            None leaves the loss unchanged.
        loss_probability: Mean payload loss in [0, 1] for ``loss_model``.
        burst_packets: Mean burst length for ``gilbert``.
        rate: Modem rate forced on the scope's senders.
        blackout: True: nothing crosses; False lifts a wider blackout.
        range_limit_m: Copies over a longer 3-D range are out of range, m.
    """

    request_id: str
    action: Literal["set", "clear", "show"] = "set"
    link: tuple[str, str] | None = None
    both_ways: bool = True
    loss_model: Literal["none", "bernoulli", "gilbert", "field"] | None = None
    loss_probability: float | None = None
    burst_packets: float | None = None
    rate: int | None = None
    blackout: bool | None = None
    range_limit_m: float | None = None


@dataclass(frozen=True, kw_only=True, slots=True)
class LossSpec:
    """A loss model as data: its kind and its parameters (the dataclass fields of the model)."""

    kind: Literal["bernoulli", "gilbert", "range", "field"]
    params: tuple[tuple[str, float], ...]


@dataclass(frozen=True, kw_only=True, slots=True)
class FaultSpec:
    """One active fault scope, as the channel applies it (mirrors ``FaultSettings``)."""

    link: tuple[str, str] | None
    both_ways: bool
    loss: LossSpec | None
    rate: int | None
    blackout: bool | None
    range_limit_m: float | None


@dataclass(frozen=True, kw_only=True, slots=True)
class FaultsApplied:
    """The emulator's answer to a :class:`FaultCommand`, on ``emulator/faults/applied``.

    Attributes:
        request_id: The command answered ("" when the command could not be decoded).
        ok: Whether the command was applied.
        error: Why not, one line, when not ok.
        applied_at_s: Mission time it took effect, s: it applies to transmissions from then on.
        active: Every active fault scope, in the order applied.
    """

    request_id: str
    ok: bool
    error: str | None
    applied_at_s: float
    active: tuple[FaultSpec, ...]


# -------------------------------------------------------------------------------------------- truth


@dataclass(frozen=True, kw_only=True, slots=True)
class Truth:
    """A vehicle's true state from the simulator (local frame: x east, y north, depth positive down).

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time, s.
        east_m, north_m, depth_m: Position, m.
        heading_rad: Heading, rad, counter-clockwise from east (the simulator's convention).
    """

    vehicle: str
    t_s: float
    east_m: float
    north_m: float
    depth_m: float
    heading_rad: float = 0.0


# ------------------------------------------------------------------------------- simulated vehicles


@dataclass(frozen=True, kw_only=True, slots=True)
class Guidance:
    """A guidance setpoint, agent -> simulator, on the vehicle's ``guidance`` key.

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time of the keyframe it was computed at, s: it holds for the interval that starts there.
        seq: The agent's setpoint counter.
        yaw_rad: Desired yaw, rad, counter-clockwise from east.
        speed_mps: Desired speed through the water, m/s.
        surface: Ascend to (or stay at) the surface.
        recording: The side-scan data of the interval are usable (the simulator's ground-truth map).
        finished: The survey is over: the simulator stops the vehicle and closes its truth record.
    """

    vehicle: str
    t_s: float
    seq: int
    yaw_rad: float
    speed_mps: float
    surface: bool
    recording: bool
    finished: bool = False


@dataclass(frozen=True, kw_only=True, slots=True)
class GpsFix:
    """A GPS fix in a :class:`SimFrame` (local frame, isotropic ``sigma_m`` per axis)."""

    t_s: float
    east_m: float
    north_m: float
    sigma_m: float


@dataclass(frozen=True, kw_only=True, slots=True)
class SimFrame:
    """One keyframe of simulated sensor readings, simulator -> agent (``fleet.simulator.SensorFrame``).

    Attributes:
        vehicle: The vehicle.
        index: Keyframe index k >= 1; the interval ends at ``t_s = k * keyframe_s``.
        t_s, dt_s: End and length of the interval, s.
        dvl_forward_mps, dvl_left_mps: Mean velocity over ground, body frame at the interval start, m/s.
        compass_heading_rad: Compass heading at ``t_s``, rad, clockwise from north.
        depth_m: Measured depth, m.
        gps: A GPS fix at ``t_s``, or None.
    """

    vehicle: str
    index: int
    t_s: float
    dt_s: float
    dvl_forward_mps: float
    dvl_left_mps: float
    compass_heading_rad: float
    depth_m: float
    gps: GpsFix | None = None


@dataclass(frozen=True, kw_only=True, slots=True)
class FrameBatch:
    """Consecutive keyframes of one vehicle from ``first_index`` on (the simulator's history, for a late agent).

    Attributes:
        vehicle: The vehicle.
        first_index: Index asked for.
        frames: The frames the simulator still holds from ``first_index`` on, oldest first (at most a batch).
        latest_index: The newest index the simulator has produced, so the caller knows whether to ask again.
    """

    vehicle: str
    first_index: int
    frames: tuple[SimFrame, ...]
    latest_index: int


@dataclass(frozen=True, kw_only=True, slots=True)
class MissionClock:
    """The fleet's shared mission clock: mission time = ``time_scale`` x (wall time - ``epoch_wall_s``).

    Attributes:
        epoch_wall_s: Wall time (Unix seconds) of mission time 0.
        time_scale: Mission seconds per wall second.
    """

    epoch_wall_s: float
    time_scale: float


# ---------------------------------------------------------------------------------------- telemetry


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class MapImage:
    """The coverage map as a compact image, for the dashboard.

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time, s.
        origin_east_m, origin_north_m: Local position of the south-west corner of cell ``[0, 0]``, m.
        cell_m: Cell size, m.
        image: ``(rows, cols)`` uint8, row 0 south: P(W >= w_th) scaled to 0-255.
        covered_fraction: Fraction of workspace cells covered.
        mean_confidence: Grid mean of each cell's mean confidence.
        mean_image: ``(rows, cols)`` uint8, same layout as ``image``: each cell's mean confidence E[W]
            in [0.5, 1] scaled to 0-255 (``(E[W] - 0.5) / 0.5``); empty from a sender that has none.
    """

    _array_ndim: ClassVar[dict[str, int]] = {"image": 2, "mean_image": 2}

    vehicle: str
    t_s: float
    origin_east_m: float
    origin_north_m: float
    cell_m: float
    image: npt.NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 0), dtype=np.uint8))
    covered_fraction: float = 0.0
    mean_confidence: float = 0.5
    mean_image: npt.NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 0), dtype=np.uint8))

    __eq__ = _eq_with_arrays


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class PoseGraph:
    """The vehicle's smoothed trajectory and its multi-vehicle graph, for the dashboard.

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time, s.
        times_s: ``(n,)`` float64 keyframe times, s.
        poses: ``(n, 3)`` float64 ``[east_m, north_m, heading_rad]``, own poses.
        cov_xy_m2: ``(n, 2, 2)`` float32 position covariances (east, north), m².
        teammates: Teammate of each row of ``teammate_poses``.
        teammate_poses: ``(k, 4)`` float64 ``[t_s, east_m, north_m, heading_rad]`` of teammates at
            communication times.
        ranges: ``(r, 3)`` float64 ``[own_t_s, teammate_t_s, range_m]`` range factors, with
            ``range_teammates`` naming each row's teammate.
        range_teammates: Teammate of each row of ``ranges``.
        t_sw_s: Start of the sliding window, s.
        odometry: ``(m, 2)`` float64 ``[t_a_s, t_b_s]``: the composed odometry (change-in-pose) factors
            the vehicle received, each joining the teammate's poses at those two times (rows of
            ``teammate_poses``), with ``odometry_teammates`` naming each row's teammate.
        odometry_teammates: Teammate of each row of ``odometry``.
        range_fates: One per row of ``ranges``: ``delivered`` (measured here from the teammate's packet,
            which arrived whole) or ``acknowledged`` (measured by the teammate from this vehicle's
            transmission and reported back: that packet is known to have reached it). Empty from a
            sender that has none.
    """

    _array_ndim: ClassVar[dict[str, int]] = {
        "times_s": 1,
        "poses": 2,
        "cov_xy_m2": 3,
        "teammate_poses": 2,
        "ranges": 2,
        "odometry": 2,
    }

    vehicle: str
    t_s: float
    times_s: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0,), dtype=np.float64))
    poses: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float64))
    cov_xy_m2: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 2, 2), dtype=np.float32))
    teammates: tuple[str, ...] = ()
    teammate_poses: npt.NDArray[np.float64] = field(
        default_factory=lambda: np.zeros((0, 4), dtype=np.float64)
    )
    ranges: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float64))
    range_teammates: tuple[str, ...] = ()
    t_sw_s: float = 0.0
    odometry: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2), dtype=np.float64))
    odometry_teammates: tuple[str, ...] = ()
    range_fates: tuple[Literal["delivered", "acknowledged"], ...] = ()

    __eq__ = _eq_with_arrays


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Plan:
    """The planned survey, for the dashboard.

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time, s.
        planner: ``adaptive``, ``zero-error`` or ``worst-case``.
        waypoints: ``(k, 2)`` float64 ``[east_m, north_m]``: the plan's legs one after the other (from an
            agent: every leg, flown, current and projected).
        track_index: Index of the current leg (the one approached or followed), -1 when there is none.
        spacing_m: Spacing chosen for the next track, m.
        leg_starts: ``(L,)`` int64, ascending: the row of ``waypoints`` where each leg starts (leg ``i``
            is ``waypoints[leg_starts[i]:leg_starts[i + 1]]``); empty from a sender that has none.
    """

    _array_ndim: ClassVar[dict[str, int]] = {"waypoints": 2, "leg_starts": 1}

    vehicle: str
    t_s: float
    planner: str
    waypoints: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2), dtype=np.float64))
    track_index: int = 0
    spacing_m: float = 0.0
    leg_starts: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))

    __eq__ = _eq_with_arrays


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Status:
    """The vehicle's status and current estimate, for the dashboard.

    Attributes:
        vehicle: The vehicle.
        t_s: Mission time, s.
        mode: What it is doing (``survey``, ``turn``, ``surface``, ``done``, ...).
        east_m, north_m, heading_rad: Current estimate (heading counter-clockwise from east).
        cov_xy_m2: ``(2, 2)`` float64 position covariance, m².
        path_length_m: Distance travelled, m.
        covered_fraction: Fraction of workspace cells covered.
        acomms_sent, acomms_received: Packets sent and received.
        router_connected: Whether the agent's Zenoh session reaches the router.
        done: Mission complete.
        recording: Whether the side-scan data are usable over the keyframe interval that starts at
            ``t_s`` (the guidance's ``recording``); None from a sender that does not say.
    """

    _array_ndim: ClassVar[dict[str, int]] = {"cov_xy_m2": 2}

    vehicle: str
    t_s: float
    mode: str
    east_m: float
    north_m: float
    heading_rad: float
    cov_xy_m2: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((2, 2), dtype=np.float64))
    path_length_m: float = 0.0
    covered_fraction: float = 0.0
    acomms_sent: int = 0
    acomms_received: int = 0
    router_connected: bool = True
    done: bool = False
    recording: bool | None = None

    __eq__ = _eq_with_arrays


Message: TypeAlias = (
    AcousticTx
    | AcousticRx
    | TxReport
    | PacketEvent
    | FaultCommand
    | FaultsApplied
    | Truth
    | Guidance
    | SimFrame
    | FrameBatch
    | MissionClock
    | MapImage
    | PoseGraph
    | Plan
    | Status
)
MESSAGE_TYPES: Final[tuple[type, ...]] = (
    AcousticTx,
    AcousticRx,
    TxReport,
    PacketEvent,
    FaultCommand,
    FaultsApplied,
    Truth,
    Guidance,
    SimFrame,
    FrameBatch,
    MissionClock,
    MapImage,
    PoseGraph,
    Plan,
    Status,
)
M = TypeVar("M")


# ------------------------------------------------------------------------------------ field codecs


class _Bad(Exception):
    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


_Enc = Callable[[Any, str], Any]
_Dec = Callable[[Any, str], Any]


def _type_name(v: Any) -> str:
    return type(v).__name__


def _scalar(tp: type) -> tuple[_Enc, _Dec]:
    if tp is bool:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, bool | np.bool_):
                return bool(v)
            raise _Bad("type", f"expected bool, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if not isinstance(v, bool):
                raise _Bad("type", f"expected bool, got {_type_name(v)}")
            return v

    elif tp is int:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_):
                return int(v)
            raise _Bad("type", f"expected int, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if isinstance(v, bool) or not isinstance(v, int):
                raise _Bad("type", f"expected int, got {_type_name(v)}")
            return v

    elif tp is float:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_):
                f = float(v)
                if not math.isfinite(f):
                    raise _Bad("non_finite", f"expected a finite number, got {f!r}")
                return f
            raise _Bad("type", f"expected float, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise _Bad("type", f"expected float, got {_type_name(v)}")
            f = float(v)
            if not math.isfinite(f):
                raise _Bad("non_finite", f"expected a finite number, got {f!r}")
            return f

    elif tp is str:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, str):
                return v
            raise _Bad("type", f"expected str, got {_type_name(v)}")

        dec = enc

    elif tp is bytes:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, bytes | bytearray | memoryview):
                return bytes(v)
            raise _Bad("type", f"expected bytes, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if not isinstance(v, bytes):
                raise _Bad("type", f"expected bytes, got {_type_name(v)}")
            return v

    else:  # pragma: no cover - programming error in a message definition
        raise TypeError(f"unsupported field type {tp!r}")
    return enc, dec


def _array(dtype_arg: Any) -> tuple[_Enc, _Dec]:
    want: type | None = None
    args = typing.get_args(dtype_arg)
    if args:
        scalar = typing.get_origin(args[0]) or args[0]
        if isinstance(scalar, type) and issubclass(scalar, np.generic):
            want = scalar

    def check(a: np.ndarray[Any, Any]) -> None:
        if a.dtype.kind not in _ARRAY_KINDS or a.dtype.fields is not None:
            raise _Bad("array", f"dtype {a.dtype} is not a numeric dtype")
        if want is not None and not issubclass(a.dtype.type, want):
            raise _Bad("array", f"expected dtype {want.__name__}, got {a.dtype}")
        if a.ndim > _MAX_NDIM:
            raise _Bad("array", f"{a.ndim} dimensions, at most {_MAX_NDIM}")

    def enc(v: Any, p: str) -> Any:
        if not isinstance(v, np.ndarray):
            raise _Bad("type", f"expected a numpy array, got {_type_name(v)}")
        check(v)
        return [v.dtype.str, list(v.shape), np.ascontiguousarray(v).tobytes()]

    def dec(v: Any, p: str) -> Any:
        if not (isinstance(v, list) and len(v) == 3):
            raise _Bad("array", "expected [dtype, shape, data]")
        dtype_str, shape, data = v
        if not isinstance(dtype_str, str) or not isinstance(data, bytes) or not isinstance(shape, list):
            raise _Bad("array", "expected [dtype: str, shape: list, data: bytes]")
        if len(shape) > _MAX_NDIM or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise _Bad("array", f"bad shape {shape!r}")
        try:
            dtype = np.dtype(dtype_str)
        except TypeError as exc:
            raise _Bad("array", f"bad dtype {dtype_str!r}") from exc
        if dtype.kind not in _ARRAY_KINDS or dtype.fields is not None or dtype.itemsize == 0:
            raise _Bad("array", f"dtype {dtype_str!r} is not a numeric dtype")
        if math.prod(shape) * dtype.itemsize != len(data):
            raise _Bad("array", f"{len(data)} bytes do not hold shape {shape} of {dtype}")
        a = np.frombuffer(data, dtype=dtype).reshape(shape)
        check(a)
        return a

    return enc, dec


def _compile(tp: Any) -> tuple[_Enc, _Dec]:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _compile_class(tp)
    if origin is np.ndarray:
        return _array(typing.get_args(tp)[1])
    if origin is Literal:
        allowed = typing.get_args(tp)

        def lit(v: Any, p: str) -> Any:
            if isinstance(v, bool) or v not in allowed:
                raise _Bad("type", f"expected one of {', '.join(map(repr, allowed))}, got {v!r}")
            return v

        return lit, lit
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(members) != 1:  # pragma: no cover - programming error
            raise TypeError(f"only X | None unions are supported, got {tp!r}")
        inner_enc, inner_dec = _compile(members[0])

        def opt_enc(v: Any, p: str) -> Any:
            return None if v is None else inner_enc(v, p)

        def opt_dec(v: Any, p: str) -> Any:
            return None if v is None else inner_dec(v, p)

        return opt_enc, opt_dec
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            item_enc, item_dec = _compile(args[0])

            def var_enc(v: Any, p: str) -> Any:
                if not isinstance(v, tuple | list):
                    raise _Bad("type", f"expected a tuple, got {_type_name(v)}")
                return [item_enc(x, f"{p}[{i}]") for i, x in enumerate(v)]

            def var_dec(v: Any, p: str) -> Any:
                if not isinstance(v, list):
                    raise _Bad("type", f"expected a list, got {_type_name(v)}")
                return tuple(item_dec(x, f"{p}[{i}]") for i, x in enumerate(v))

            return var_enc, var_dec
        parts = [_compile(a) for a in args]

        def fix_enc(v: Any, p: str) -> Any:
            if not isinstance(v, tuple | list) or len(v) != len(parts):
                raise _Bad("type", f"expected a tuple of {len(parts)}, got {v!r}")
            return [e(x, f"{p}[{i}]") for i, ((e, _), x) in enumerate(zip(parts, v, strict=True))]

        def fix_dec(v: Any, p: str) -> Any:
            if not isinstance(v, list) or len(v) != len(parts):
                raise _Bad("type", f"expected a list of {len(parts)}, got {v!r}")
            return tuple(d(x, f"{p}[{i}]") for i, ((_, d), x) in enumerate(zip(parts, v, strict=True)))

        return fix_enc, fix_dec
    if isinstance(tp, type):
        return _scalar(tp)
    raise TypeError(f"unsupported field type {tp!r}")  # pragma: no cover - programming error


_CLASS_CODECS: dict[type, tuple[_Enc, _Dec]] = {}


def _compile_class(cls: type) -> tuple[_Enc, _Dec]:
    cached = _CLASS_CODECS.get(cls)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    codecs = {n: _compile(hints[n]) for n in names}
    ndims: dict[str, int] = getattr(cls, "_array_ndim", {})
    name_set = frozenset(names)
    required = frozenset(
        f.name for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )

    def join(p: str, n: str) -> str:
        return f"{p}.{n}" if p else n

    def enc(v: Any, p: str) -> Any:
        if not isinstance(v, cls):
            raise _Bad("type", f"expected {cls.__name__}, got {_type_name(v)}")
        out: dict[str, Any] = {}
        for n in names:
            x = getattr(v, n)
            if n in ndims and isinstance(x, np.ndarray) and x.ndim != ndims[n]:
                raise _Bad("array", f"{join(p, n)}: expected {ndims[n]} dimensions, got shape {x.shape}")
            try:
                out[n] = codecs[n][0](x, join(p, n))
            except _Bad as exc:
                raise _Bad(exc.reason, f"{join(p, n)}: {exc}") from None
        return out

    def dec(v: Any, p: str) -> Any:
        if not isinstance(v, dict):
            raise _Bad("type", f"{p or cls.__name__}: expected a map of fields, got {_type_name(v)}")
        keys = set(v)
        if not (required <= keys <= name_set):
            missing, extra = sorted(required - keys), sorted(map(str, keys - name_set))
            raise _Bad("fields", f"{p or cls.__name__}: missing fields {missing}, unknown fields {extra}")
        kwargs: dict[str, Any] = {}
        for n in names:
            if n not in v:  # an older sender's message: the field's default
                continue
            try:
                x = codecs[n][1](v[n], join(p, n))
            except _Bad as exc:
                raise _Bad(exc.reason, f"{join(p, n)}: {exc}") from None
            if n in ndims and x.ndim != ndims[n]:
                raise _Bad("array", f"{join(p, n)}: expected {ndims[n]} dimensions, got shape {x.shape}")
            kwargs[n] = x
        return cls(**kwargs)

    _CLASS_CODECS[cls] = (enc, dec)
    return enc, dec


_BY_NAME: Final[dict[str, type]] = {cls.__name__: cls for cls in MESSAGE_TYPES}
for _cls in MESSAGE_TYPES:
    _compile_class(_cls)


# ------------------------------------------------------------------------------------------- public


def encode(message: Message) -> bytes:
    """Encode a message for Zenoh.

    Raises:
        TelemetryEncodeError: Not a message type, a field of the wrong type, a non-finite number or an
            unsupported array (the message names the field).
    """
    cls = type(message)
    if cls not in _CLASS_CODECS or cls.__name__ not in _BY_NAME:
        raise TelemetryEncodeError(f"{cls.__name__} is not a telemetry message type")
    try:
        body = _CLASS_CODECS[cls][0](message, "")
    except _Bad as exc:
        raise TelemetryEncodeError(f"{cls.__name__}.{exc}") from None
    packed: bytes = msgpack.packb({"v": CODEC_VERSION, "t": cls.__name__, "d": body}, use_bin_type=True)
    return packed


@overload
def decode(data: bytes | bytearray | memoryview, expected: type[M]) -> M: ...
@overload
def decode(data: bytes | bytearray | memoryview, expected: None = None) -> Message: ...
def decode(data: bytes | bytearray | memoryview, expected: type[Any] | None = None) -> Any:
    """Decode and validate a message, of type ``expected`` when given.

    Raises:
        TelemetryDecodeError: Anything wrong with ``data`` (see its ``reason``).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TelemetryDecodeError(f"expected bytes, got {_type_name(data)}", "not_bytes")
    raw = bytes(data)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise TelemetryDecodeError(f"{len(raw)} B is over the {MAX_MESSAGE_BYTES} B limit", "too_large")
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise TelemetryDecodeError(f"not msgpack: {type(exc).__name__}: {exc}", "malformed") from exc
    if not isinstance(obj, dict) or set(obj) != {"v", "t", "d"}:
        raise TelemetryDecodeError("not a message envelope {v, t, d}", "envelope")
    if obj["v"] != CODEC_VERSION or isinstance(obj["v"], bool):
        raise TelemetryDecodeError(f"codec version {obj['v']!r}, this codec reads {CODEC_VERSION}", "version")
    name = obj["t"]
    cls = _BY_NAME.get(name) if isinstance(name, str) else None
    if cls is None:
        raise TelemetryDecodeError(f"unknown message type {name!r}", "unknown_type")
    if expected is not None and cls is not expected:
        raise TelemetryDecodeError(f"expected {expected.__name__}, got {name}", "unexpected_type")
    try:
        return _CLASS_CODECS[cls][1](obj["d"], "")
    except _Bad as exc:
        raise TelemetryDecodeError(f"{name}: {exc}", exc.reason) from None
    except (TypeError, ValueError) as exc:  # a field value the dataclass itself refuses
        raise TelemetryDecodeError(f"{name}: {exc}", "type") from exc


class MessageDecoder:
    """Decodes messages at a process's boundary: a bad one is counted by reason and dropped.

    Not thread-safe: owned by the thread that owns the component (house style 10). In strict mode (the
    test suite) a rejection raises the :class:`TelemetryDecodeError` instead.

    Args:
        component: Name in the rejection log.
        rejections: Counter to record into; by default a new one.
        strict: Passed to a new counter (None: from ``FLEET_STRICT``).
    """

    def __init__(
        self,
        component: str = "telemetry_codec",
        *,
        rejections: RejectionCounter | None = None,
        strict: bool | None = None,
    ) -> None:
        self.rejections = rejections if rejections is not None else RejectionCounter(component, strict=strict)
        self.accepted = 0

    @overload
    def decode(self, data: bytes | bytearray | memoryview, expected: type[M]) -> M | None: ...
    @overload
    def decode(self, data: bytes | bytearray | memoryview, expected: None = None) -> Message | None: ...
    def decode(self, data: bytes | bytearray | memoryview, expected: type[Any] | None = None) -> Any:
        """The message (of type ``expected`` when given), or None (counted) when ``data`` is not valid.

        An ``acoustic/rx`` key carries two types: decode with ``expected=None`` and dispatch on the type.
        """
        try:
            message = decode(data, expected)
        except TelemetryDecodeError as exc:
            self.rejections.reject(exc.reason, str(exc), error=exc)
            return None
        self.accepted += 1
        return message
