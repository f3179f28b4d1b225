"""The fleet's Zenoh messages (everything except the bit-packed acoustic packet itself), as frozen dataclasses.

Every message is a frozen dataclass (house style 5); :mod:`fleet.wire.codec` puts them on the wire.
Values are checked where they are built (``__post_init__``), so a message that exists is valid.

Which message goes on which key (``fleet.keys``)::

                                 TxReport         emulator -> sender, once per transmission
    emulator/events              PacketEvent      one per transmission and one per copy, with its fate
    emulator/faults/set          FaultCommand     operator -> emulator
    emulator/faults/applied      FaultsApplied    emulator -> everyone (and its queryable latest state)
    sim/truth/<v>                Truth            simulator -> emulator (true positions)
    vehicle/<v>/setpoint         Setpoint         agent -> simulator, once per keyframe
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
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from fleet.modem import MODEM_RATES

__all__ = [
    "MESSAGE_TYPES",
    "AcousticRx",
    "AcousticTx",
    "FaultCommand",
    "FaultSpec",
    "FaultsApplied",
    "FrameBatch",
    "GpsFix",
    "LossSpec",
    "MapImage",
    "Message",
    "MissionClock",
    "PacketEvent",
    "Plan",
    "PoseGraph",
    "Setpoint",
    "SimFrame",
    "Status",
    "Truth",
    "TxReport",
]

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
        payload: The packet (``fleet.wire.packet``), at most the rate's capacity (else refused).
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

    def __post_init__(self) -> None:
        """A command that exists is one the emulator can apply (the one place its values are checked).

        Raises:
            ValueError: Naming the field and the value: a probability outside [0, 1], a loss model without
                its probability, a burst shorter than a packet, an unknown modem rate, a range limit that is
                not positive, or a link that is not two different names.
        """
        if not self.request_id:
            raise ValueError("request_id must not be empty")
        if self.link is not None and (len(self.link) != 2 or not all(self.link) or self.link[0] == self.link[1]):
            raise ValueError(f"link must be two different vehicles, got {self.link!r}")
        p = self.loss_probability
        if p is not None and not (math.isfinite(p) and 0.0 <= p <= 1.0):
            raise ValueError(f"loss_probability must be a probability in [0, 1], got {p!r}")
        if self.loss_model not in (None, "none") and p is None:
            raise ValueError(f"loss_probability is required with loss model {self.loss_model!r}")
        if self.burst_packets is not None and not (math.isfinite(self.burst_packets) and self.burst_packets >= 1.0):
            raise ValueError(f"burst_packets must be >= 1 packet, got {self.burst_packets!r}")
        if self.rate is not None and not 0 <= self.rate < len(MODEM_RATES):
            raise ValueError(f"rate must be a modem rate in [0, {len(MODEM_RATES) - 1}], got {self.rate!r}")
        r = self.range_limit_m
        if r is not None and not (math.isfinite(r) and r > 0.0):
            raise ValueError(f"range_limit_m must be a range > 0 m, got {r!r}")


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
class Setpoint:
    """A guidance setpoint, agent -> simulator, on the vehicle's ``setpoint`` key.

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
    """One keyframe of simulated sensor readings, simulator -> agent (``vehicle_agent.beliefs.SensorFrame``).

    Attributes:
        vehicle: The vehicle.
        index: Keyframe index k >= 1; the interval ends at ``t_s = k * keyframe_s``.
        t_s, dt_s: End and length of the interval, s.
        dvl_forward_mps, dvl_left_mps: Mean velocity over ground, body frame at the interval start, m/s.
        compass_heading_rad: Compass heading at ``t_s``, rad, clockwise from north.
        depth_m: Measured depth, m.
        gps: A GPS fix at ``t_s``, or None.
        recording: Whether the side-scan sonar logged over the interval as the vehicle flew it (its
            setpoint's ``recording``; False while adrift or held); None from a sender that does not say.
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
    recording: bool | None = None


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
    | Setpoint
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
    Setpoint,
    SimFrame,
    FrameBatch,
    MissionClock,
    MapImage,
    PoseGraph,
    Plan,
    Status,
)
