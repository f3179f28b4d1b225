"""The acoustic channel between vehicles: a pure, event-driven model with no I/O and no threads.

Used by the emulator's Zenoh router process and by the deterministic in-process runner alike. Each
:meth:`ChannelModel.transmit` returns the sender's :class:`TxEvent` (accepted, or refused with a reason)
and schedules one arrival per other vehicle; :meth:`ChannelModel.due` releases arrivals with their final
fate as :class:`RxEvent`. Per copy, in order of precedence::

    out_of_range   range beyond the acoustic horizon or an injected range limit   (no signal)
    blackout       the link is blacked out by a fault                             (no signal)
    half_duplex    the receiver was transmitting during part of the reception
    collision      another signal overlapped this one at the receiver (both lose)
    sync_loss | bernoulli | gilbert | range_loss        the link's loss model    (dropped)
    complete_loss  -> fate range_only: arrival time (so a range) but no payload
    frame_loss     -> fate partial: the surviving frames and a mask
    otherwise      -> fate delivered

A copy still on the water when an emulator restarted from its checkpoint is ``emulator_down``
(:meth:`ChannelModel.abandon`): nobody was there to deliver it.

Physics: time of flight is the true 3-D distance between the sender's position at send time and the
receiver's position at send time, over the sound speed (receiver motion during the flight, at most a few
metres at survey speed, is ignored; so is ray bending). The reception occupies
``[send + flight, send + flight + airtime]`` at the receiver; its end is the physical arrival time, when
:meth:`~ChannelModel.due` releases it. The receiver's timestamp ``arrival_time_s`` adds Gaussian timing
noise of ``range_sigma_m / c``, so the one-way-travel-time range ``c (arrival - send - airtime)`` has
error N(0, range_sigma_m²). Signals still present when dropped by a loss model (sync loss included) can
collide with others; blacked-out or out-of-range ones cannot.

Ordering guarantee: time never goes backwards. Every ``transmit`` time must be >= every earlier
``transmit`` time and >= the arrival time of everything ``due`` has already released (else ValueError).
Then an arrival's fate is final once ``due`` has returned it: no later transmission can overlap a
reception that has ended. Call ``due(t)`` no later than ``t`` = the arrival time (``next_due_s``) to
deliver on time. Because of this rule the model only keeps, per vehicle, its latest transmission and
the arrivals still able to overlap a future one (reception end > the latest transmit time): the
history stays bounded by the traffic in flight.

Faults (:class:`FaultSettings`) apply to transmissions submitted after :meth:`~ChannelModel.apply_faults`;
copies already in flight keep the loss, blackout and range limit drawn when they were sent.

Randomness comes only from the ``np.random.Generator`` given to the model, drawn in a fixed order (one
timing-noise draw per receiver, receivers sorted by name, then the loss draws), so a seeded run is
reproducible. Not thread-safe: owned by one thread.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal, TypeAlias

import numpy as np

from channel_emulator.loss_models import (
    BernoulliLoss,
    FieldLoss,
    GilbertElliottLoss,
    LinkLossState,
    LossModel,
    LossOutcome,
    RangeLoss,
    draw_loss,
)
from fleet.errors import ConfigError
from fleet.modem import MODEM_RATES, ModemRate, airtime_s, distance_3d_m, modem_rate, owtt_range_m

__all__ = [
    "DROP_REASONS",
    "REFUSE_REASONS",
    "ChannelCounters",
    "ChannelModel",
    "ChannelParams",
    "DropReason",
    "Fate",
    "FaultSettings",
    "LinkCounters",
    "RefuseReason",
    "RxEvent",
    "TxEvent",
    "TxResult",
    "measured_range_m",
]

Fate = Literal["delivered", "range_only", "partial", "dropped"]
DropReason = Literal[
    "sync_loss", "bernoulli", "gilbert", "range_loss", "blackout", "out_of_range", "collision", "half_duplex",
    "emulator_down",
]
RefuseReason = Literal[
    "too_large", "outside_slot", "slot_overrun", "busy", "bad_rate", "unknown_sender", "bad_position"
]
RxReason = DropReason | Literal["complete_loss", "frame_loss"]
Link = tuple[str, str]
Position = Sequence[float]

DROP_REASONS: Final[tuple[DropReason, ...]] = (
    "sync_loss",
    "bernoulli",
    "gilbert",
    "range_loss",
    "blackout",
    "out_of_range",
    "collision",
    "half_duplex",
    "emulator_down",
)
REFUSE_REASONS: Final[tuple[RefuseReason, ...]] = (
    "too_large",
    "outside_slot",
    "slot_overrun",
    "busy",
    "bad_rate",
    "unknown_sender",
    "bad_position",
)
_STOCHASTIC_DROPS: Final = frozenset({"sync_loss", "bernoulli", "gilbert", "range_loss"})
_EPS_S: Final = 1e-9  # slot-boundary tolerance for float round-off


def _raise_problems(prefix: str, problems: Iterator[tuple[str, Any, str]]) -> None:
    for name, value, expected in problems:
        raise ConfigError(f"{prefix}.{name} must be {expected}, got {value!r}")


def _loss_problems(prefix: str, model: Any) -> Iterator[tuple[str, Any, str]]:
    if not isinstance(model, BernoulliLoss | GilbertElliottLoss | RangeLoss | FieldLoss):
        yield prefix, model, "a loss model (BernoulliLoss, GilbertElliottLoss, RangeLoss or FieldLoss)"
        return
    for name, value, expected in model.problems():
        yield f"{prefix}.{name}", value, expected


# ------------------------------------------------------------------------------------------- parameters


@dataclass(frozen=True, kw_only=True)
class ChannelParams:
    """The channel's fixed parameters.

    Attributes:
        sound_speed_mps: Sound speed, m/s (iso-velocity).
        range_sigma_m: Ranging noise, m; applied as receiver timestamp noise of ``range_sigma_m / c``.
        default_rate: Modem rate used when ``transmit`` is given none.
        overhead_s: Fixed time per packet on the water (preamble, detection, probe), s.
        tdma_slot_s: TDMA slot length, s.
        tdma_order: Slot owners in cycle order (a name may appear more than once); empty: no TDMA.
        tdma_epoch_s: Start of slot 0, s.
        guard_s: End of each slot kept free for propagation, s: a packet must end by slot end − guard.
        max_range_m: Acoustic horizon, m: beyond it every copy is ``out_of_range``.
        loss: Loss model of every link without an entry in ``link_loss``.
        link_loss: Loss model per directed link ``(sender, receiver)``; give both directions for both ways.
    """

    sound_speed_mps: float = 1500.0
    range_sigma_m: float = 3.0
    default_rate: int = 1
    overhead_s: float = 1.0
    tdma_slot_s: float = 10.0
    tdma_order: tuple[str, ...] = ()
    tdma_epoch_s: float = 0.0
    guard_s: float = 3.0
    max_range_m: float = 10000.0
    loss: LossModel = field(default_factory=FieldLoss)
    link_loss: Mapping[Link, LossModel] = field(default_factory=dict)

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not 1000.0 <= self.sound_speed_mps <= 2000.0:
            yield "sound_speed_mps", self.sound_speed_mps, "a sound speed in [1000, 2000] m/s"
        if not self.range_sigma_m >= 0:
            yield "range_sigma_m", self.range_sigma_m, "a standard deviation >= 0"
        if self.default_rate not in range(len(MODEM_RATES)) or isinstance(self.default_rate, bool):
            yield "default_rate", self.default_rate, f"a modem rate in [0, {len(MODEM_RATES) - 1}]"
        if not self.overhead_s >= 0:
            yield "overhead_s", self.overhead_s, "a duration >= 0"
        if not self.tdma_slot_s > 0:
            yield "tdma_slot_s", self.tdma_slot_s, "a slot length > 0"
        if not 0 <= self.guard_s < self.tdma_slot_s:
            yield "guard_s", self.guard_s, "a guard time in [0, tdma_slot_s)"
        if not math.isfinite(self.tdma_epoch_s):
            yield "tdma_epoch_s", self.tdma_epoch_s, "a finite time"
        if any(not isinstance(n, str) or not n for n in self.tdma_order):
            yield "tdma_order", self.tdma_order, "a list of vehicle names"
        if not self.max_range_m > 0:
            yield "max_range_m", self.max_range_m, "a range > 0"
        yield from _loss_problems("loss", self.loss)
        for (s, r), model in self.link_loss.items():
            yield from _loss_problems(f"link_loss.{s}>{r}", model)

    def slot_owner(self, t_s: float) -> str | None:
        """The vehicle whose TDMA slot contains ``t_s``; None without TDMA."""
        if not self.tdma_order:
            return None
        k = math.floor((t_s - self.tdma_epoch_s) / self.tdma_slot_s + _EPS_S)
        return self.tdma_order[k % len(self.tdma_order)]

    def next_slot_start(self, name: str, t_s: float) -> float:
        """Start of ``name``'s first slot beginning at or after ``t_s``, s (``t_s`` itself without TDMA).

        Raises:
            ValueError: TDMA is on and ``name`` owns no slot.
        """
        if not self.tdma_order:
            return t_s
        if name not in self.tdma_order:
            raise ValueError(f"{name!r} owns no TDMA slot (tdma_order: {', '.join(self.tdma_order)})")
        n = len(self.tdma_order)
        k = math.ceil((t_s - self.tdma_epoch_s) / self.tdma_slot_s - _EPS_S)
        while self.tdma_order[k % n] != name:
            k += 1
        return self.tdma_epoch_s + k * self.tdma_slot_s


@dataclass(frozen=True, kw_only=True)
class FaultSettings:
    """Operator-injected faults on one scope: every link, one link both ways, or one directed link.

    A field left None inherits from the less specific scope (all links < both ways < directed), then
    from :class:`ChannelParams`. Applying settings replaces any earlier settings of the same scope.

    Attributes:
        link: ``(a, b)``, or None for every link.
        both_ways: The settings cover a→b and b→a (else only a→b).
        loss: Loss model replacing the link's (see :func:`~channel_emulator.loss_models.loss_from`).
        rate: Modem rate forced on transmissions from a vehicle of the scope (a packet that then does not
            fit is refused ``too_large``). A broadcast has one rate, so this is per sender: a directed
            scope's sender, either end of a both-ways scope, or every vehicle.
        blackout: True: nothing crosses the link (``blackout``); False lifts a wider blackout.
        range_limit_m: Copies over a longer 3-D range are ``out_of_range``, m.
    """

    link: Link | None = None
    both_ways: bool = True
    loss: LossModel | None = None
    rate: int | None = None
    blackout: bool | None = None
    range_limit_m: float | None = None

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if self.link is not None and (
            len(self.link) != 2
            or not all(isinstance(n, str) and n for n in self.link)
            or self.link[0] == self.link[1]
        ):
            yield "link", self.link, "a pair of two different vehicle names"
        if self.loss is not None:
            yield from _loss_problems("loss", self.loss)
        if self.rate is not None and (
            isinstance(self.rate, bool) or self.rate not in range(len(MODEM_RATES))
        ):
            yield "rate", self.rate, f"a modem rate in [0, {len(MODEM_RATES) - 1}]"
        if self.range_limit_m is not None and not self.range_limit_m > 0:
            yield "range_limit_m", self.range_limit_m, "a range > 0"

    @property
    def scope(self) -> tuple[str, ...]:
        """``()`` for every link, ``("both", a, b)`` with a < b, or ``("dir", sender, receiver)``."""
        if self.link is None:
            return ()
        a, b = self.link
        return ("both", *sorted((a, b))) if self.both_ways else ("dir", a, b)


# --------------------------------------------------------------------------------------------- events


@dataclass(frozen=True, kw_only=True, slots=True)
class TxEvent:
    """The sender's side of one transmission.

    Attributes:
        packet_id: Sequence number given by the model to every ``transmit`` call.
        sender: Transmitting vehicle.
        send_time_s: Start of transmission, s.
        accepted: Whether the packet went on the water.
        reason: Why it was refused, None if accepted.
        rate: Modem rate used (after any fault override).
        n_bytes: Payload size, bytes.
        n_frames: Frames the payload occupies at ``rate``.
        airtime_s: Time on the water, s (0 if refused before the rate and size were checked).
        receivers: Vehicles an arrival was scheduled for, sorted (empty if refused).
    """

    packet_id: int
    sender: str
    send_time_s: float
    accepted: bool
    reason: RefuseReason | None
    rate: int
    n_bytes: int
    n_frames: int
    airtime_s: float
    receivers: tuple[str, ...] = ()


TxResult: TypeAlias = TxEvent
"""What :meth:`ChannelModel.transmit` returns: the sender's :class:`TxEvent`."""


@dataclass(frozen=True, kw_only=True, slots=True)
class RxEvent:
    """One receiver's copy of one accepted transmission, with its final fate.

    Attributes:
        packet_id, sender, receiver: Which transmission and which copy.
        fate: ``delivered``, ``range_only`` (complete loss), ``partial`` (frame loss) or ``dropped``.
        reason: The drop reason, ``complete_loss`` / ``frame_loss`` for range_only / partial, else None.
        send_time_s: Transmission start, s (in the packet header with synchronised clocks).
        due_time_s: Physical end of reception, s: when the model releases this event.
        arrival_time_s: The receiver's arrival timestamp with timing noise, s; None if nothing was
            detected (every ``dropped`` fate).
        rate, n_bytes, airtime_s: The packet's modem rate, payload size (bytes) and airtime (s).
        payload: The whole payload when delivered, else None.
        frames: The frames received, in order (all when delivered, the survivors when partial).
        frame_mask: One flag per frame of the packet, True if received; empty when nothing was detected.
        range_3d_true_m: True 3-D range at send time, m.
        range_3d_measured_m: One-way-travel-time range ``c (arrival - send - airtime)``, m, when detected.
    """

    packet_id: int
    sender: str
    receiver: str
    fate: Fate
    reason: RxReason | None
    send_time_s: float
    due_time_s: float
    arrival_time_s: float | None
    rate: int
    n_bytes: int
    airtime_s: float
    payload: bytes | None
    frames: tuple[bytes, ...]
    frame_mask: tuple[bool, ...]
    range_3d_true_m: float
    range_3d_measured_m: float | None


def measured_range_m(event: RxEvent, *, sound_speed_mps: float = 1500.0) -> float | None:
    """The range a receiver measures from an event, m: ``c (arrival - send - airtime)``; None if undetected.

    ``sound_speed_mps`` is the receiver's assumed sound speed (with the model's, it equals
    ``event.range_3d_measured_m``).
    """
    if event.arrival_time_s is None:
        return None
    return owtt_range_m(
        send_time_s=event.send_time_s,
        arrival_time_s=event.arrival_time_s,
        airtime_s=event.airtime_s,
        sound_speed_mps=sound_speed_mps,
    )


# ------------------------------------------------------------------------------------------- counters


@dataclass(frozen=True, kw_only=True)
class LinkCounters:
    """Copies on one directed link: ``sent = delivered + range_only + partial + sum(dropped) + pending``."""

    sent: int = 0
    delivered: int = 0
    range_only: int = 0
    partial: int = 0
    dropped: Mapping[str, int] = field(default_factory=dict)
    pending: int = 0

    @property
    def accounted(self) -> int:
        """``delivered + range_only + partial + sum(dropped) + pending`` (equals ``sent``)."""
        return self.delivered + self.range_only + self.partial + sum(self.dropped.values()) + self.pending


@dataclass(frozen=True, kw_only=True)
class ChannelCounters(LinkCounters):
    """Totals over all links, plus the sender side.

    Attributes:
        transmitted: Accepted transmissions (``sent`` counts their per-receiver copies).
        refused: Refused transmissions by reason.
        links: Per directed link ``(sender, receiver)`` that carried traffic.
        transmitted_by: Accepted transmissions per sender.
        refused_by: Refused transmissions per sender, by reason.
    """

    transmitted: int = 0
    refused: Mapping[str, int] = field(default_factory=dict)
    links: Mapping[Link, LinkCounters] = field(default_factory=dict)
    transmitted_by: Mapping[str, int] = field(default_factory=dict)
    refused_by: Mapping[str, Mapping[str, int]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form; links keyed ``"sender>receiver"``."""

        def link(c: LinkCounters) -> dict[str, Any]:
            return {
                "sent": c.sent,
                "delivered": c.delivered,
                "range_only": c.range_only,
                "partial": c.partial,
                "dropped": dict(sorted(c.dropped.items())),
                "pending": c.pending,
            }

        return {
            "transmitted": self.transmitted,
            "refused": dict(sorted(self.refused.items())),
            **link(self),
            "links": {f"{s}>{r}": link(c) for (s, r), c in sorted(self.links.items())},
            "transmitted_by": dict(sorted(self.transmitted_by.items())),
            "refused_by": {k: dict(sorted(v.items())) for k, v in sorted(self.refused_by.items())},
        }


class _LinkCount:
    __slots__ = ("delivered", "dropped", "partial", "pending", "range_only", "sent")

    def __init__(self) -> None:
        self.sent = self.delivered = self.range_only = self.partial = self.pending = 0
        self.dropped: Counter[str] = Counter()

    def frozen(self) -> LinkCounters:
        return LinkCounters(
            sent=self.sent,
            delivered=self.delivered,
            range_only=self.range_only,
            partial=self.partial,
            dropped=dict(self.dropped),
            pending=self.pending,
        )


# ---------------------------------------------------------------------------------------------- model


@dataclass(frozen=True, slots=True)
class _LinkConfig:
    loss: LossModel
    blackout: bool
    range_limit_m: float


class _Arrival:
    """One scheduled copy; the flags are set while it can still overlap later traffic."""

    __slots__ = (
        "absent",
        "collided",
        "count",
        "dist_m",
        "end_s",
        "frames",
        "half_duplex",
        "jitter_s",
        "mask",
        "outcome",
        "receiver",
        "start_s",
        "tx",
    )

    tx: TxEvent
    receiver: str
    frames: tuple[bytes, ...]
    dist_m: float
    start_s: float
    end_s: float
    jitter_s: float
    absent: DropReason | None  # out_of_range or blackout: no signal reaches the receiver
    outcome: LossOutcome
    mask: tuple[bool, ...] | None
    count: _LinkCount
    half_duplex: bool
    collided: bool

    def __init__(self) -> None:
        self.half_duplex = False
        self.collided = False


class ChannelModel:
    """The acoustic channel: schedules per-receiver arrivals and resolves their fates.

    See the module docstring for the physics, the order of precedence of fates and the ordering
    guarantee. One thread owns it; no I/O, no clocks of its own: times are given by the caller.

    Args:
        params: Channel parameters (validated: invalid ones raise :class:`~fleet.errors.ConfigError`).
        rng: Source of all randomness.
    """

    def __init__(self, params: ChannelParams, rng: np.random.Generator) -> None:
        _raise_problems("channel", params.problems())
        self._params = params
        self._rng = rng
        self._c = params.sound_speed_mps
        self._sigma_t_s = params.range_sigma_m / params.sound_speed_mps
        self._next_packet_id = 0
        self._next_seq = 0
        self._last_tx_s = -math.inf  # latest transmit time
        self._released_s = -math.inf  # latest arrival time released by due()
        self._tx_interval: dict[str, tuple[float, float]] = {}  # vehicle -> its latest transmission
        self._listening: dict[str, list[_Arrival]] = {}  # receiver -> copies that can still overlap
        self._heap: list[tuple[float, int, _Arrival]] = []
        self._faults: dict[tuple[str, ...], tuple[int, FaultSettings]] = {}
        self._fault_order = 0
        self._link_cache: dict[Link, _LinkConfig] = {}
        self._rate_cache: dict[str, int | None] = {}
        self._loss_state: dict[Link, LinkLossState] = {}
        self._links: dict[Link, _LinkCount] = {}
        self._transmitted_by: Counter[str] = Counter()
        self._refused_by: dict[str, Counter[str]] = {}

    # --------------------------------------------------------------------------------- properties

    @property
    def params(self) -> ChannelParams:
        return self._params

    @property
    def faults(self) -> tuple[FaultSettings, ...]:
        """Active fault settings, in the order they were applied."""
        return tuple(s for _, s in sorted(self._faults.values(), key=lambda e: e[0]))

    @property
    def pending(self) -> int:
        """Arrivals scheduled and not yet released by :meth:`due`."""
        return len(self._heap)

    def next_due_s(self) -> float | None:
        """Arrival time of the next pending arrival, s; None if nothing is pending."""
        return self._heap[0][0] if self._heap else None

    @property
    def counters(self) -> ChannelCounters:
        """A snapshot of all counters; exact at any time (pending copies are counted as pending)."""
        links = {k: c.frozen() for k, c in self._links.items()}
        dropped: Counter[str] = Counter()
        for c in links.values():
            dropped.update(c.dropped)
        refused: Counter[str] = Counter()
        for by in self._refused_by.values():
            refused.update(by)
        return ChannelCounters(
            sent=sum(c.sent for c in links.values()),
            delivered=sum(c.delivered for c in links.values()),
            range_only=sum(c.range_only for c in links.values()),
            partial=sum(c.partial for c in links.values()),
            dropped=dict(dropped),
            pending=sum(c.pending for c in links.values()),
            transmitted=sum(self._transmitted_by.values()),
            refused=dict(refused),
            links=links,
            transmitted_by=dict(self._transmitted_by),
            refused_by={k: dict(v) for k, v in self._refused_by.items()},
        )

    # ------------------------------------------------------------------------------------- faults

    def apply_faults(self, settings: FaultSettings) -> None:
        """Apply fault settings to transmissions submitted from now on (replacing the same scope's).

        Raises:
            ConfigError: The settings are invalid (message names the field and value).
        """
        _raise_problems("faults", settings.problems())
        self._fault_order += 1
        self._faults[settings.scope] = (self._fault_order, settings)
        self._link_cache.clear()
        self._rate_cache.clear()

    def clear_faults(self) -> None:
        """Remove every fault; transmissions from now on see the channel of :class:`ChannelParams`."""
        self._faults.clear()
        self._link_cache.clear()
        self._rate_cache.clear()

    def _link_config(self, s: str, r: str) -> _LinkConfig:
        cfg = self._link_cache.get((s, r))
        if cfg is not None:
            return cfg
        p = self._params
        loss: LossModel = p.link_loss.get((s, r), p.loss)
        blackout = False
        limit: float | None = None
        for scope in ((), ("both", *sorted((s, r))), ("dir", s, r)):  # least to most specific
            entry = self._faults.get(scope)
            if entry is None:
                continue
            f = entry[1]
            loss = f.loss if f.loss is not None else loss
            blackout = f.blackout if f.blackout is not None else blackout
            limit = f.range_limit_m if f.range_limit_m is not None else limit
        cfg = _LinkConfig(loss, blackout, p.max_range_m if limit is None else min(limit, p.max_range_m))
        self._link_cache[(s, r)] = cfg
        return cfg

    def _rate_override(self, sender: str) -> int | None:
        if sender in self._rate_cache:
            return self._rate_cache[sender]
        best: tuple[int, int, int] | None = None  # (specificity, order, rate)
        for scope, (order, f) in self._faults.items():
            if f.rate is None:
                continue
            if not scope:
                level = 0
            elif scope[0] == "both" and sender in scope[1:]:
                level = 1
            elif scope[0] == "dir" and scope[1] == sender:
                level = 2
            else:
                continue
            if best is None or (level, order) > best[:2]:
                best = (level, order, f.rate)
        rate = None if best is None else best[2]
        self._rate_cache[sender] = rate
        return rate

    # ----------------------------------------------------------------------------------- channel

    def next_slot_start(self, name: str, t_s: float) -> float:
        """Start of ``name``'s next TDMA slot at or after ``t_s``, s (see :meth:`ChannelParams.next_slot_start`)."""
        return self._params.next_slot_start(name, t_s)

    def airtime_s(self, rate: int, n_bytes: int) -> float:
        """Airtime of a packet of ``n_bytes`` at ``rate`` on this channel, s."""
        return airtime_s(rate, n_bytes, overhead_s=self._params.overhead_s)

    def _refuse(self, tx: TxEvent) -> TxEvent:
        assert tx.reason is not None
        self._refused_by.setdefault(tx.sender, Counter())[tx.reason] += 1
        return tx

    def transmit(
        self,
        sender: str,
        t_s: float,
        payload: bytes,
        positions: Mapping[str, Position],
        rate: int | None = None,
    ) -> TxResult:
        """Put a packet on the water (or refuse it) and schedule one arrival per other vehicle.

        Args:
            sender: Transmitting vehicle.
            t_s: Start of transmission, s; never earlier than an earlier transmit or a released arrival.
            payload: Bytes to send; split into the rate's frames in order, never truncated.
            positions: True ``(east_m, north_m, depth_m)`` of every vehicle at ``t_s``; every vehicle
                other than the sender is a receiver.
            rate: Modem rate, 0 to 5; None for ``params.default_rate``. A fault's rate overrides both.

        Returns:
            The sender's event: accepted, or refused with ``too_large``, ``outside_slot``,
            ``slot_overrun``, ``busy`` (its previous packet is still on the water), ``bad_rate``,
            ``unknown_sender`` (not in ``positions``) or ``bad_position`` (a non-finite position).

        Raises:
            ValueError: ``t_s`` is not finite or goes back in time (see the ordering guarantee).
        """
        if not math.isfinite(t_s):
            raise ValueError(f"transmit time must be finite, got {t_s!r}")
        floor_s = max(self._last_tx_s, self._released_s)
        if t_s < floor_s:
            raise ValueError(f"transmit at {t_s} s goes back in time (channel is at {floor_s} s)")
        self._last_tx_s = t_s
        payload = bytes(payload)
        pid = self._next_packet_id
        self._next_packet_id += 1
        override = self._rate_override(sender)
        eff_rate = override if override is not None else (self._params.default_rate if rate is None else rate)
        tx = TxEvent(packet_id=pid, sender=sender, send_time_s=t_s, accepted=False, reason=None, rate=eff_rate,
                     n_bytes=len(payload), n_frames=0, airtime_s=0.0)
        checked = self._check(tx, positions)
        if isinstance(checked, TxEvent):
            return self._refuse(checked)
        mr = checked
        air = self.airtime_s(eff_rate, len(payload))
        fb = mr.frame_bytes
        n_frames = max(1, -(-len(payload) // fb))
        frames = tuple(payload[i * fb : (i + 1) * fb] for i in range(n_frames))
        end_tx_s = t_s + air
        self._tx_interval[sender] = (t_s, end_tx_s)
        # Half-duplex: the sender stops hearing whatever reaches it while it transmits.
        for a in self._prune(sender, t_s):
            if a.start_s < end_tx_s and t_s < a.end_s:
                a.half_duplex = True
        receivers = tuple(sorted(n for n in positions if n != sender))
        tx = dataclasses.replace(tx, accepted=True, n_frames=n_frames, airtime_s=air, receivers=receivers)
        self._transmitted_by[sender] += 1
        jitter = self._rng.normal(0.0, self._sigma_t_s, len(receivers)) if self._sigma_t_s > 0 else None
        for i, r in enumerate(receivers):
            self._schedule_copy(tx, frames, r, positions, 0.0 if jitter is None else float(jitter[i]))
        return tx

    def _check(self, tx: TxEvent, positions: Mapping[str, Position]) -> ModemRate | TxEvent:
        """The modem rate of an acceptable transmission, or ``tx`` refused with its reason."""
        sender, t_s, n_bytes = tx.sender, tx.send_time_s, tx.n_bytes
        if sender not in positions:
            return dataclasses.replace(tx, reason="unknown_sender")
        for pos in positions.values():
            if len(pos) != 3 or not all(math.isfinite(v) for v in pos):
                return dataclasses.replace(tx, reason="bad_position")
        try:
            mr = modem_rate(tx.rate)
        except ValueError:
            return dataclasses.replace(tx, reason="bad_rate")
        n_frames = max(1, -(-n_bytes // mr.frame_bytes))
        air = self.airtime_s(tx.rate, n_bytes)
        sized = dataclasses.replace(tx, n_frames=n_frames, airtime_s=air)
        if n_bytes > mr.max_bytes:
            return dataclasses.replace(sized, reason="too_large")
        prev = self._tx_interval.get(sender)
        if prev is not None and prev[1] > t_s:
            return dataclasses.replace(sized, reason="busy")
        p = self._params
        if p.tdma_order:
            if p.slot_owner(t_s) != sender:
                return dataclasses.replace(sized, reason="outside_slot")
            k = math.floor((t_s - p.tdma_epoch_s) / p.tdma_slot_s + _EPS_S)
            slot_end_s = p.tdma_epoch_s + (k + 1) * p.tdma_slot_s
            if t_s + air > slot_end_s - p.guard_s + _EPS_S:
                return dataclasses.replace(sized, reason="slot_overrun")
        return mr

    def _schedule_copy(
        self, tx: TxEvent, frames: tuple[bytes, ...], r: str, positions: Mapping[str, Position], jitter_s: float
    ) -> None:
        """One receiver's copy of an accepted transmission: its fate drawn, its arrival on the heap."""
        sender, t_s = tx.sender, tx.send_time_s
        dist = distance_3d_m(positions[sender], positions[r])
        a = _Arrival()
        a.tx = tx
        a.frames = frames
        a.receiver = r
        a.dist_m = dist
        a.start_s = t_s + dist / self._c
        a.end_s = a.start_s + tx.airtime_s
        a.jitter_s = jitter_s
        a.mask = None
        cfg = self._link_config(sender, r)
        if dist > cfg.range_limit_m:
            a.absent, a.outcome = "out_of_range", "ok"
        elif cfg.blackout:
            a.absent, a.outcome = "blackout", "ok"
        else:
            a.absent = None
            state = self._loss_state.get((sender, r))
            if state is None:
                state = self._loss_state[(sender, r)] = LinkLossState(cfg.loss)
            state.use(cfg.loss)
            a.outcome, a.mask = draw_loss(state, range_m=dist, n_frames=len(frames), rng=self._rng)
            own = self._tx_interval.get(r)
            if own is not None and own[0] < a.end_s and a.start_s < own[1]:
                a.half_duplex = True
            for b in self._prune(r, t_s):
                if b.absent is None and b.start_s < a.end_s and a.start_s < b.end_s:
                    b.collided = a.collided = True
            self._listening[r].append(a)
        count = self._links.get((sender, r))
        if count is None:
            count = self._links[(sender, r)] = _LinkCount()
        count.sent += 1
        count.pending += 1
        a.count = count
        heapq.heappush(self._heap, (a.end_s, self._next_seq, a))
        self._next_seq += 1

    def _prune(self, receiver: str, t_s: float) -> list[_Arrival]:
        """The receiver's copies whose reception has not ended by ``t_s`` (the rest can overlap nothing)."""
        lst = self._listening.get(receiver)
        if lst is None:
            lst = self._listening[receiver] = []
        elif any(b.end_s <= t_s for b in lst):
            lst[:] = [b for b in lst if b.end_s > t_s]
        return lst

    def due(self, t_s: float) -> list[RxEvent]:
        """Release every arrival with arrival time <= ``t_s``, in arrival order, with its final fate.

        ``t_s`` may be ``math.inf`` to drain everything (then no later transmission is possible).
        """
        out: list[RxEvent] = []
        heap = self._heap
        while heap and heap[0][0] <= t_s:
            end_s, _, a = heapq.heappop(heap)
            out.append(self._release(a))
            self._released_s = max(self._released_s, end_s)
        return out

    def abandon(self, t_s: float, reason: DropReason = "emulator_down") -> list[RxEvent]:
        """Drop every arrival due at or before ``t_s`` with ``reason``, in arrival order: copies that were on
        the water while the channel was not there to deliver them (an emulator restarted from its
        checkpoint). Counted like any other drop, so ``sent`` still balances."""
        out: list[RxEvent] = []
        heap = self._heap
        while heap and heap[0][0] <= t_s:
            end_s, _, a = heapq.heappop(heap)
            a.absent = reason
            out.append(self._release(a))
            self._released_s = max(self._released_s, end_s)
        return out

    def _release(self, a: _Arrival) -> RxEvent:
        tx = a.tx
        outcome: LossOutcome = a.outcome
        fate: Fate
        reason: RxReason | None
        if a.absent is not None:
            fate, reason = "dropped", a.absent
        elif a.half_duplex:
            fate, reason = "dropped", "half_duplex"
        elif a.collided:
            fate, reason = "dropped", "collision"
        elif outcome in _STOCHASTIC_DROPS:
            fate, reason = "dropped", outcome  # type: ignore[assignment]
        elif outcome == "complete_loss":
            fate, reason = "range_only", "complete_loss"
        elif outcome == "frame_loss":
            fate, reason = "partial", "frame_loss"
        else:
            fate, reason = "delivered", None
        count = a.count
        count.pending -= 1
        arrival: float | None = None
        measured: float | None = None
        payload: bytes | None = None
        frames: tuple[bytes, ...] = ()
        mask: tuple[bool, ...] = ()
        if fate == "dropped":
            count.dropped[reason] += 1  # type: ignore[index]
        else:
            arrival = a.end_s + a.jitter_s
            measured = self._c * (arrival - tx.send_time_s - tx.airtime_s)
            if fate == "delivered":
                count.delivered += 1
                payload, frames, mask = b"".join(a.frames), a.frames, (True,) * len(a.frames)
            elif fate == "partial":
                count.partial += 1
                assert a.mask is not None
                mask = a.mask
                frames = tuple(f for f, k in zip(a.frames, mask, strict=True) if k)
            else:
                count.range_only += 1
                mask = (False,) * len(a.frames)
        return RxEvent(
            packet_id=tx.packet_id,
            sender=tx.sender,
            receiver=a.receiver,
            fate=fate,
            reason=reason,
            send_time_s=tx.send_time_s,
            due_time_s=a.end_s,
            arrival_time_s=arrival,
            rate=tx.rate,
            n_bytes=tx.n_bytes,
            airtime_s=tx.airtime_s,
            payload=payload,
            frames=frames,
            frame_mask=mask,
            range_3d_true_m=a.dist_m,
            range_3d_measured_m=measured,
        )
