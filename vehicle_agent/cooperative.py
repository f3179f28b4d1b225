"""Decentralised cooperative trajectory estimation over the acoustic channel (paper section 4).

Each vehicle keeps, besides its own sliding-window smoother, a *local multi-vehicle graph*: its own
keyframes for all of the window, and teammates' poses only at communication times, linked by the
teammates' own dead-reckoning (change-in-pose factors they composed and sent), the ranges measured from
one-way travel times, and the GPS fixes they shared. :class:`CooperativeEstimator` builds the packets a
vehicle sends and turns the packets it receives into factors of its :class:`TrajectorySmoother`.

What a packet from j tells receiver i (``fleet.wire.packet``; the design is ``docs/cooperative_estimation.md``):

* j's change in pose from its *outgoing contact point* for i (j's last transmission i confirmed, by the ack
  bits in i's packets; j's start pose before any) to j's pose at this slot;
* the range j measured from i's latest transmission it heard, with j's change in pose from that reception
  to now;
* j's latest GPS fix with its change in pose to now;
* an ack bit (j received i's most recent transmission) and j's depth.

All of a packet's changes in pose end at the same pose and come from one chain, so they overlap. The
receiver orders their start poses in time and, with the *subtraction property* (paper eq. 45), turns them
into consecutive segments that start at the newest pose of j it already has: for ``C = A ∘ B`` (A from a
to b, B from b to the send pose), ``A = C ∘ B⁻¹`` and, in GTSAM's right-perturbation convention,
``Σ_A = Ad(B) (Σ_C − Σ_B) Ad(B)ᵀ``; a known chain ``A`` is removed from the front with
``Σ_B = Σ_C − Ad(B⁻¹) Σ_A Ad(B⁻¹)ᵀ``. Quantisation on the wire can leave such a difference slightly
indefinite; its eigenvalues are then raised to a floor of a quarter of the nominal odometry noise over the
segment (never lowered: the floor can only make the estimate more cautious).

Never counted twice: packets are keyed by (sender, slot), ranges by (sender, the slot they were measured
from), fixes by (sender, fix time); a start pose older than the newest pose of j already in the graph is
not re-linked (its information is in the graph already, or it is dropped and counted as ``stale``). Only
raw own measurements travel: a vehicle sends its own odometry, ranges and fixes, never its estimate.

The sliding window (``max_window_start``) keeps every own keyframe a teammate may still attach a range to:
the own transmissions after the last one each teammate reported a range from, back at most
``estimator.max_contact_age_s``. Marginalising older states eliminates own and teammate poses together and
leaves one joint prior over the window start and the teammates' live poses (the contact points and later).

**Re-synchronisation after a teammate lost its state** (a restart without its journal; one that lost a few
acks): contact points only ever move forward, so a packet whose contact point for me moved backwards
(to its start pose, or an older slot) says the teammate has forgotten what I confirmed. Then (1) I send my
next packets from my start pose (``confirmed_slot`` back to None; my odometry from the start is kept as
one composed factor, ``_odo_prefix``, so it can always be sent), which a fresh teammate can use at once;
(2) a packet that starts from a pose of the teammate I no longer hold as a node, but whose chain to my
newest node of it I composed (``_Teammate.chain_from``: from its start pose and from the last
``_CHAIN_FROM_KEEP`` node times), is used through the same subtraction as any other, its covariance
widened by the wire's quantisation of two long chains (``_resync_widening``), counted ``resynced``;
(3) only a packet that was used is acknowledged, so a contact point is always a pose the receiver holds.
Within a slot or two each way the bookkeeping is back in step instead of dropping every later packet as
``unknown_contact``.

Ranges between two teammates (N > 2): a packet of j carries, per teammate k, the range j measured from k's
latest transmission it heard; a third vehicle i attaches it between j's pose at that time (a new point of
j's chain, from the change in pose j sent with it) and k's pose at that transmission, when that is a node of
its graph (i decoded the same packet of k's). Each is used once per receiver, keyed by (j, k's slot); it is
a raw measurement of j's, so it is in i's graph once, and in j's and k's own graphs independently.

Not thread-safe: owned by the vehicle's owner thread, with its smoother.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import gtsam
import numpy as np
import numpy.typing as npt

from fleet.config import Config
from fleet.errors import FleetError
from fleet.modem import owtt_range_m, project_range_2d
from fleet.rejections import RejectionCounter
from fleet.wire.messages import AcousticRx
from fleet.wire.packet import (
    CoopPacket,
    EncodeError,
    FixReport,
    PacketDecoder,
    PoseChange,
    RangeReport,
    TeammateReport,
    encode,
)
from vehicle_agent.beliefs import Odometry, PositionFix, yaw_from_heading
from vehicle_agent.smoother import TrajectorySmoother

__all__ = ["CooperativeEstimator", "TdmaSchedule", "compose_chain", "subtract_head", "subtract_tail"]

_log = logging.getLogger(__name__)

_TIME_EPS_S: Final = 1e-6
_FLOOR_FRACTION: Final = 0.25  # eigenvalue floor of a subtracted covariance, in nominal odometry noise
_TOF_SPEED_MPS: Final = 1.5  # pose motion during the time of flight, for the range's variance
_CHAIN_FROM_KEEP: Final = 32  # past node times of a teammate whose chain to its newest node is kept
_QUANT_VAR_FRACTION: Final = 0.04  # variance error of a covariance on the wire (10-bit log sigmas), fraction


class TdmaSchedule:
    """The fleet's TDMA slots: slot ``k`` starts at ``epoch + k * slot_s`` and belongs to ``order[k % n]``."""

    def __init__(self, order: Sequence[str], slot_s: float, epoch_s: float = 0.0) -> None:
        self.order = tuple(order)
        self.slot_s = float(slot_s)
        self.epoch_s = float(epoch_s)

    def time_of(self, slot: int) -> float:
        return self.epoch_s + slot * self.slot_s

    def slot_at(self, t_s: float) -> int | None:
        """The slot starting exactly at ``t_s`` (within 1 µs), or None."""
        k = round((t_s - self.epoch_s) / self.slot_s)
        return k if abs(self.time_of(k) - t_s) < _TIME_EPS_S else None

    def owner(self, slot: int) -> str:
        return self.order[slot % len(self.order)]

    def latest_slot_before(self, name: str, t_s: float) -> int | None:
        """``name``'s latest slot starting strictly before ``t_s``; None if none since the epoch."""
        n, idx = len(self.order), self.order.index(name)
        k = math.ceil((t_s - self.epoch_s) / self.slot_s - _TIME_EPS_S) - 1  # latest slot starting < t_s
        k -= (k - idx) % n
        return k if k >= 0 else None

    def next_slot_after(self, name: str, slot: int) -> int:
        """``name``'s first slot after ``slot``."""
        n, idx = len(self.order), self.order.index(name)
        k = slot + 1
        return k + (idx - k) % n


# ----------------------------------------------------------------------------------------- pose algebra


def _pose(pc: PoseChange) -> gtsam.Pose2:
    return gtsam.Pose2(pc.dx_m, pc.dy_m, pc.dtheta_rad)


def compose_chain(
    steps: Sequence[tuple[gtsam.Pose2, npt.NDArray[np.float64]]],
    start: tuple[gtsam.Pose2, npt.NDArray[np.float64]] | None = None,
) -> tuple[gtsam.Pose2, npt.NDArray[np.float64]]:
    """Compose independent consecutive changes in pose: value and covariance (GTSAM body tangent).

    ``start``, a chain already composed, continues it: the same arithmetic, in the same order, as composing
    its steps and ``steps`` in one call.
    """
    delta, cov = (gtsam.Pose2(), np.zeros((3, 3))) if start is None else start
    for d, q in steps:
        ad = d.inverse().AdjointMap()
        delta = delta.compose(d)
        cov = ad @ cov @ ad.T + q
    return delta, cov


def _floor_psd(cov: npt.NDArray[np.float64], nominal: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], bool]:
    """``cov`` with its eigenvalues (in units of the nominal standard deviations) raised to the floor."""
    s = np.sqrt(np.diag(nominal))
    m = (cov / s[:, None]) / s[None, :]
    m = 0.5 * (m + m.T)
    w, v = np.linalg.eigh(m)
    floor = _FLOOR_FRACTION
    raised = bool(np.any(w < floor))
    w = np.maximum(w, floor)
    out = (v * w) @ v.T
    out = out * s[:, None] * s[None, :]
    return 0.5 * (out + out.T), raised


def subtract_tail(
    whole: tuple[gtsam.Pose2, npt.NDArray[np.float64]], tail: tuple[gtsam.Pose2, npt.NDArray[np.float64]],
) -> tuple[gtsam.Pose2, npt.NDArray[np.float64]]:
    """The head A of ``whole = A ∘ tail``: ``A = C ∘ B⁻¹``, ``Σ_A = Ad(B) (Σ_C − Σ_B) Ad(B)ᵀ`` (eq. 45)."""
    c, sc = whole
    b, sb = tail
    a = c.compose(b.inverse())
    ad = b.AdjointMap()
    return a, ad @ (sc - sb) @ ad.T


def subtract_head(
    whole: tuple[gtsam.Pose2, npt.NDArray[np.float64]], head: tuple[gtsam.Pose2, npt.NDArray[np.float64]],
) -> tuple[gtsam.Pose2, npt.NDArray[np.float64]]:
    """The tail B of ``whole = head ∘ B``: ``B = A⁻¹ ∘ C``, ``Σ_B = Σ_C − Ad(B⁻¹) Σ_A Ad(B⁻¹)ᵀ``."""
    c, sc = whole
    a, sa = head
    b = a.inverse().compose(c)
    ad = b.inverse().AdjointMap()
    return b, sc - ad @ sa @ ad.T


def _extend_chains(mate: _Teammate, t_b: float, seg: tuple[gtsam.Pose2, npt.NDArray[np.float64]]) -> None:
    """Every kept chain of ``mate`` now ends at its new node ``t_b`` (re-synchronisation bookkeeping)."""
    for t, chain in mate.chain_from.items():
        mate.chain_from[t] = compose_chain([chain, seg])
    mate.chain_from[t_b] = (gtsam.Pose2(), np.zeros((3, 3)))
    kept = sorted(t for t in mate.chain_from if t != 0.0)[-_CHAIN_FROM_KEEP:]
    mate.chain_from = {t: c for t, c in mate.chain_from.items() if t == 0.0 or t in kept}


def _resync_widening(
    whole: tuple[gtsam.Pose2, npt.NDArray[np.float64]], head: tuple[gtsam.Pose2, npt.NDArray[np.float64]],
) -> npt.NDArray[np.float64]:
    """The covariance a segment subtracted from two long chains is widened by: both covariances travel
    with 10-bit log-scaled sigmas (a few per cent of their variance each), which a long chain makes far
    larger than the short segment itself. Never narrows anything."""
    ad = (head[0].inverse().compose(whole[0])).inverse().AdjointMap()
    spread = np.diag(whole[1]) + np.diag(ad @ head[1] @ ad.T)
    out: npt.NDArray[np.float64] = np.diag(_QUANT_VAR_FRACTION * spread)
    return out


# ----------------------------------------------------------------------------------------- teammates


@dataclass
class _Teammate:
    """What vehicle i knows of teammate j."""

    name: str
    index: int
    symbol: str
    # j's poses in the graph from the latest contact point on: time -> key, and the segment factors
    # between consecutive ones (value, covariance), for the subtraction.
    node_times: list[float] = field(default_factory=list)
    node_keys: dict[float, int] = field(default_factory=dict)
    segments: dict[tuple[float, float], tuple[gtsam.Pose2, npt.NDArray[np.float64]]] = field(default_factory=dict)
    counter: int = 0
    contact_t_s: float | None = None  # j's contact point for me in its latest packet (0.0: start pose)
    packets: set[int] = field(default_factory=set)  # slots of j's packets already used
    used_ranges: set[int] = field(default_factory=set)  # my slots j reported ranges from, used
    used_fixes: set[float] = field(default_factory=set)
    last_rx_slot: int | None = None  # j's latest slot I decoded
    last_range: tuple[int, float] | None = None  # (j's slot, 2-D range) I measured latest, payload or not
    confirmed_slot: int | None = None  # my latest transmission j confirmed (my outgoing contact point)
    reported_slot: int | None = None  # my latest slot j reported a range from
    ranges_drawn: list[tuple[float, float, float]] = field(default_factory=list)  # (own t, j's t, range)
    # Re-synchronisation (see the module docstring): j's chain from each past node time to its newest node;
    # the newest contact point j reported for me (None: its start pose; -1: no packet yet).
    chain_from: dict[float, tuple[gtsam.Pose2, npt.NDArray[np.float64]]] = field(default_factory=dict)
    peer_contact_slot: int | None = -1


class CooperativeEstimator:
    """Packets out, packets in, for one vehicle of a team; adds factors to that vehicle's smoother.

    Args:
        name: this vehicle.
        cfg: the mission (team = ``cfg.vehicles`` in order; TDMA from ``cfg.channel``).
        smoother: this vehicle's smoother (shared with its coverage estimator).
        rejections: where malformed and unusable packets are counted.
    """

    def __init__(self, name: str, cfg: Config, smoother: TrajectorySmoother, rejections: RejectionCounter) -> None:
        self.name = name
        self.cfg = cfg
        self.team = tuple(cfg.vehicles)
        self.index = self.team.index(name)
        self.schedule = TdmaSchedule(self.team, cfg.channel.tdma_slot_s)
        self.smoother = smoother
        self.rejections = rejections
        self.decoder = PacketDecoder(len(self.team), rejections=rejections)
        self.mates: dict[str, _Teammate] = {
            m: _Teammate(m, i, chr(ord("A") + i)) for i, m in enumerate(self.team) if m != name
        }
        dt = cfg.estimator.keyframe_s
        sd = cfg.noise.dvl_sigma_mps * dt
        sh = math.radians(cfg.noise.heading_rw_sigma_deg_per_sqrt_s) * math.sqrt(dt)
        self._nominal_q = np.diag([sd * sd, sd * sd, sh * sh])
        # Own raw odometry per keyframe (keyframe k's Odometry ends at k) and keyframe times, from the
        # oldest pose a packet may still start a change in pose at.
        self._odo_from_k = 0
        self._odo_prefix: tuple[gtsam.Pose2, npt.NDArray[np.float64]] = (gtsam.Pose2(), np.zeros((3, 3)))
        self._odo: list[Odometry | None] = [None]
        self._times: list[float] = [0.0]
        # The changes in pose the last packet sent, by their first keyframe: (last keyframe, composed). With
        # no teammate heard a packet's change runs from the start pose, so composing it anew for every packet
        # would cost the whole mission's keyframes; the next packet extends it by the keyframes since.
        self._since_memo: dict[int, tuple[int, tuple[gtsam.Pose2, npt.NDArray[np.float64]]]] = {}
        self._since_used: set[int] = set()
        self._fix: tuple[PositionFix, int] | None = None
        self._sent: list[int] = []  # my slots sent, ascending
        self.stats: Counter[str] = Counter()
        self.sent_bytes: list[int] = []
        self.received = 0
        self.used_at: list[float] = []  # send times of the teammates' packets used
        self._third_used: set[tuple[str, int]] = set()  # (j, k's slot): ranges j took from k, used here

    # ------------------------------------------------------------------------------------ own data

    def on_keyframe(self, k: int, odo: Odometry) -> None:
        """Record own keyframe ``k``'s odometry (call for every keyframe, in order)."""
        if k != self._odo_from_k + len(self._odo):
            raise FleetError(f"keyframe {k} out of order (expected {self._odo_from_k + len(self._odo)})")
        self._odo.append(odo)
        self._times.append(float(odo.t_s))

    def on_fix(self, fix: PositionFix, k: int) -> None:
        self._fix = (fix, k)

    def _k_at(self, t_s: float) -> int | None:
        """Own keyframe at ``t_s`` (the nearest within half a keyframe), if still recorded."""
        i = bisect.bisect_left(self._times, t_s - 0.5 * self.cfg.estimator.keyframe_s)
        if i < len(self._times) and abs(self._times[i] - t_s) <= 0.5 * self.cfg.estimator.keyframe_s + _TIME_EPS_S:
            return self._odo_from_k + i
        return None

    def _since(self, k_from: int, k_to: int) -> PoseChange:
        """Own change in pose from keyframe ``k_from`` to ``k_to``, composed from the odometry."""
        self._since_used.add(k_from)
        memo = self._since_memo.get(k_from)
        if memo is not None and memo[0] <= k_to:
            k_memo, start = memo
            steps = [self._step(k) for k in range(k_memo + 1, k_to + 1)]
            d, cov = composed = compose_chain(steps, start)
        else:
            d, cov = composed = compose_chain(self._steps(k_from, k_to))
        self._since_memo[k_from] = (k_to, composed)
        return PoseChange(d.x(), d.y(), d.theta(), cov)

    def _step(self, k: int) -> tuple[gtsam.Pose2, npt.NDArray[np.float64]]:
        o = self._odo[k - self._odo_from_k]
        assert o is not None
        return gtsam.Pose2(o.dx_m, o.dy_m, o.dtheta_rad), o.cov

    def _steps(self, k_from: int, k_to: int) -> list[tuple[gtsam.Pose2, npt.NDArray[np.float64]]]:
        steps = []
        if k_from < self._odo_from_k:  # from the start pose, past what was pruned: its composition first
            assert k_from == 0, f"keyframe {k_from} was pruned"
            steps.append(self._odo_prefix)
            k_from = self._odo_from_k
        steps.extend(self._step(k) for k in range(k_from + 1, k_to + 1))
        return steps

    # ------------------------------------------------------------------------------------ sending

    def make_packet(self, slot: int, depth_m: float) -> bytes | None:
        """This vehicle's packet for ``slot`` (the newest keyframe is the pose at the slot's start)."""
        k_now = self._odo_from_k + len(self._odo) - 1
        t_now = self.schedule.time_of(slot)
        self._since_used = set()
        reports = []
        for m in self.team:
            if m == self.name:
                continue
            mate = self.mates[m]
            k_c = 0 if mate.confirmed_slot is None else self._k_at(self.schedule.time_of(mate.confirmed_slot))
            if k_c is None:
                k_c = self._odo_from_k
            rng = None
            if mate.last_range is not None:
                their_slot, r = mate.last_range
                k_r = self._k_at(self.schedule.time_of(their_slot))
                if k_r is not None:
                    rng = RangeReport(their_slot, r, self._since(k_r, k_now))
            last_j = self.schedule.latest_slot_before(m, t_now)
            ack = last_j is not None and mate.last_rx_slot == last_j
            reports.append(TeammateReport(mate.index, ack, mate.confirmed_slot, self._since(k_c, k_now), rng))
        fix = None
        if self._fix is not None:
            f, k_f = self._fix
            oldest_contact = min(
                (self.schedule.time_of(m.confirmed_slot) if m.confirmed_slot is not None else -1.0)
                for m in self.mates.values()
            )
            if f.t_s > oldest_contact and k_f >= self._odo_from_k:
                fix = FixReport(float(round(f.t_s)), f.east_m, f.north_m, f.sigma_m, self._since(k_f, k_now))
        packet = CoopPacket(self.index, slot, max(0.0, depth_m), tuple(reports), fix)
        try:
            data = encode(packet, len(self.team))
        except EncodeError as exc:
            self.rejections.reject("packet_encode", f"slot {slot}: {exc}")
            return None
        self._sent.append(slot)
        self.sent_bytes.append(len(data))
        self._since_memo = {k: v for k, v in self._since_memo.items() if k in self._since_used}
        self._prune_own()
        return data

    def _prune_own(self) -> None:
        """Forget own odometry older than every pose a packet may still start at."""
        keep_t = self._times[-1]
        for mate in self.mates.values():
            t_c = 0.0 if mate.confirmed_slot is None else self.schedule.time_of(mate.confirmed_slot)
            keep_t = min(keep_t, t_c)
            if mate.last_range is not None:
                keep_t = min(keep_t, self.schedule.time_of(mate.last_range[0]))
        if self._fix is not None:
            keep_t = min(keep_t, self._fix[0].t_s)
        k_keep = self._k_at(keep_t)
        if k_keep is None or k_keep <= self._odo_from_k:
            return
        drop = k_keep - self._odo_from_k
        steps = [self._odo_prefix]
        for o in self._odo[1 : drop + 1]:
            assert o is not None
            steps.append((gtsam.Pose2(o.dx_m, o.dy_m, o.dtheta_rad), o.cov))
        self._odo_prefix = compose_chain(steps)  # the start pose stays reachable (re-synchronisation)
        del self._odo[:drop], self._times[:drop]
        self._odo[0] = None
        self._odo_from_k = k_keep
        self._since_memo.clear()  # a change from the start pose now begins with the new prefix

    # ------------------------------------------------------------------------------------ window

    def max_window_start(self) -> int:
        """The newest window start that keeps every own keyframe a teammate may still attach a range to."""
        n = self.smoother.num_keyframes
        t_now = self._times[-1]
        bound_t = t_now
        for mate in self.mates.values():
            if mate.reported_slot is None:
                first = next((s for s in self._sent), None)
                t = self.schedule.time_of(first) if first is not None else t_now
            else:
                t = self.schedule.time_of(self.schedule.next_slot_after(self.name, mate.reported_slot))
            bound_t = min(bound_t, max(t, t_now - self.cfg.estimator.max_contact_age_s))
        k = self._k_at(bound_t)
        return n - 1 if k is None else min(k, n - 1)

    # ------------------------------------------------------------------------------------ receiving

    def on_arrival(self, rx: AcousticRx, own_depth_m: float) -> bool:
        """Use one arrival; True when factors were added (the caller then runs a global update)."""
        mate = self.mates.get(rx.sender)
        if mate is None:
            self.rejections.reject("unknown_sender", f"arrival from {rx.sender!r}, not a teammate")
            return False
        r3 = owtt_range_m(send_time_s=rx.send_time_s, arrival_time_s=rx.arrival_time_s, airtime_s=rx.airtime_s,
                          sound_speed_mps=self.cfg.channel.sound_speed_mps)
        packet = None
        if rx.fate == "delivered" and rx.payload is not None:
            packet = self.decoder.decode(rx.payload)
        their_slot = self.schedule.slot_at(rx.send_time_s)
        if packet is not None and packet.sender != mate.index:
            self.rejections.reject("packet_mismatch", f"packet from {rx.sender} names sender {packet.sender} slot {packet.slot}")
            packet = None
        if packet is not None and self.schedule.time_of(packet.slot) != rx.send_time_s:
            # On the water at another time than its slot's start: the channel stamped a transmission that
            # reached it late (after a router outage, say) with the time it went out. What the packet says
            # holds; a range from it does not (no pose of the sender's at that time is in the graph).
            self.stats["off_slot"] += 1
            r3 = math.nan
        if their_slot is not None and math.isfinite(r3) and r3 >= 0:
            depth = packet.depth_m if packet is not None else own_depth_m
            mate.last_range = (their_slot, project_range_2d(r3, own_depth_m, depth))
        if packet is None:
            self.stats["range_only"] += 1
            return False
        self.received += 1
        if packet.slot in mate.packets:
            self.stats["duplicate"] += 1
            return False
        mate.packets.add(packet.slot)
        self._check_peer_contact(mate, packet)
        used = self._use_packet(mate, packet, r3, own_depth_m)
        if used:  # acknowledged only when used: my ack makes it a contact point, a pose I must hold
            mate.last_rx_slot = max(packet.slot, mate.last_rx_slot or -1)
        return used

    def _check_peer_contact(self, mate: _Teammate, p: CoopPacket) -> None:
        """A contact point for me that moved backwards: the teammate lost its state; start over from my start."""
        rep = next((r for r in p.teammates if r.vehicle == self.index), None)
        if rep is None:
            return
        old, new = mate.peer_contact_slot, rep.contact_slot
        if old is not None and old >= 0 and (new is None or new < old):
            mate.confirmed_slot = None
            self.stats["teammate_reset"] += 1
        mate.peer_contact_slot = new

    def _new_node(self, mate: _Teammate, t_s: float, pose: gtsam.Pose2) -> int:
        key = int(gtsam.symbol(mate.symbol, mate.counter))
        mate.counter += 1
        k = self._k_at(t_s)
        anchor = max(self.smoother.window_start, k if k is not None else self.smoother.window_start)
        anchor = min(anchor, self.smoother.num_keyframes - 1)
        self.smoother.add_foreign_node(key, pose, anchor=anchor)
        bisect.insort(mate.node_times, t_s)
        mate.node_keys[t_s] = key
        return key

    def _start_node(self, mate: _Teammate) -> None:
        v = self.cfg.vehicles[mate.name]
        pose = gtsam.Pose2(v.start_east_m, v.start_north_m, yaw_from_heading(math.radians(v.start_heading_deg)))
        key = self._new_node(mate, 0.0, pose)
        mate.chain_from[0.0] = (gtsam.Pose2(), np.zeros((3, 3)))
        sm, sr = self.cfg.estimator.prior_sigma_m, math.radians(self.cfg.estimator.prior_sigma_deg)
        noise = gtsam.noiseModel.Gaussian.Covariance(np.diag([sm * sm, sm * sm, sr * sr]))
        self.smoother.add_factor(gtsam.PriorFactorPose2(key, pose, noise))

    def _nominal(self, t_a: float, t_b: float) -> npt.NDArray[np.float64]:
        steps = max(1.0, (t_b - t_a) / self.cfg.estimator.keyframe_s)
        out: npt.NDArray[np.float64] = self._nominal_q * steps
        return out

    def _use_packet(self, mate: _Teammate, p: CoopPacket, r3: float, own_depth_m: float) -> bool:
        """Add the factors of teammate ``mate``'s packet ``p``, which arrived with slant range ``r3``."""
        t_s = self.schedule.time_of(p.slot)
        rep = next(r for r in p.teammates if r.vehicle == self.index)
        if not self._move_contact(mate, rep, t_s):
            return False
        t_e = mate.node_times[-1]
        whole = (_pose(rep.since_contact), rep.since_contact.cov)
        t_c = mate.contact_t_s if mate.contact_t_s is not None else 0.0
        if t_c in mate.node_keys:
            chain = [mate.segments[(a, b)] for a, b in zip(mate.node_times[:-1], mate.node_times[1:], strict=True)]
            tail = subtract_head(whole, compose_chain(chain)) if chain else whole
            tail = (tail[0], _floor_psd(tail[1], self._nominal(t_e, t_s))[0])
        else:  # re-synchronising: the packet starts at a pose I composed to my newest node of it
            head = mate.chain_from[t_c]
            tail = subtract_head(whole, head)
            tail = (tail[0], _floor_psd(tail[1], self._nominal(t_e, t_s))[0] + _resync_widening(whole, head))
        points: dict[float, PoseChange] = {}
        attach_range = self._range_point(mate, rep, t_e, t_s, points)
        attach_fix = self._fix_point(mate, p, t_e, t_s, points)
        third = self._third_range_points(mate, p, t_e, t_s, points)
        self._add_segments(mate, t_e, tail, points, t_s)
        self._add_ranges(mate, p, r3, own_depth_m, t_s, attach_range)
        self._add_third_ranges(mate, third)
        if attach_fix is not None:
            t_f, f = attach_fix
            noise = gtsam.noiseModel.Isotropic.Sigma(2, f.sigma_m)
            self.smoother.add_factor(
                gtsam.PoseTranslationPrior2D(mate.node_keys[t_f], np.array([f.east_m, f.north_m]), noise)
            )
            mate.used_fixes.add(t_f)
        # Acks: j received my latest transmission before its slot -> my outgoing contact point for j.
        if rep.ack:
            mine = self.schedule.latest_slot_before(self.name, t_s)
            if mine is not None and mine in self._sent:
                mate.confirmed_slot = max(mine, mate.confirmed_slot or -1)
        self._update_live()
        self.stats["packets_used"] += 1
        self.used_at.append(t_s)
        return True

    def _move_contact(self, mate: _Teammate, rep: TeammateReport, t_s: float) -> bool:
        """Move j's incoming contact point to the one the packet starts from; False (counted) when the packet
        is stale or starts from a pose this vehicle does not have."""
        if mate.node_times and t_s <= mate.node_times[-1] + _TIME_EPS_S:
            self.stats["stale"] += 1
            return False
        t_c = 0.0 if rep.contact_slot is None else self.schedule.time_of(rep.contact_slot)
        if not mate.node_times and t_c == 0.0:
            self._start_node(mate)
        if t_c not in mate.node_keys:
            if mate.node_times and t_c in mate.chain_from:  # it starts from a pose I held: re-synchronise
                self.stats["resynced"] += 1
                mate.contact_t_s = t_c
                return True
            self.stats["unknown_contact"] += 1
            return False
        # Forget j's poses before the contact point: no later packet starts there.
        for t in [t for t in mate.node_times if t < t_c]:
            mate.node_times.remove(t)
            del mate.node_keys[t]
        mate.segments = {ab: s for ab, s in mate.segments.items() if ab[0] >= t_c}
        mate.contact_t_s = t_c
        return True

    def _range_point(
        self, mate: _Teammate, rep: TeammateReport, t_e: float, t_s: float, points: dict[float, PoseChange]
    ) -> tuple[float, float, int] | None:
        """The range j measured from my transmission, as ``(j's time, range, my slot)`` to attach (its start
        pose added to ``points`` when it is new), or None."""
        if rep.range is None:
            return None
        mate.reported_slot = max(rep.range.their_slot, mate.reported_slot or -1)
        if rep.range.their_slot in mate.used_ranges:
            return None
        t_r = self.schedule.time_of(rep.range.their_slot)
        if t_r > t_e + _TIME_EPS_S and t_r < t_s - _TIME_EPS_S:
            points[t_r] = rep.range.since_rx
            return (t_r, rep.range.range_m, rep.range.their_slot)
        if t_r in mate.node_keys or abs(t_r - t_s) < _TIME_EPS_S:
            return (t_r, rep.range.range_m, rep.range.their_slot)
        self.stats["stale_range"] += 1
        return None

    def _fix_point(
        self, mate: _Teammate, p: CoopPacket, t_e: float, t_s: float, points: dict[float, PoseChange]
    ) -> tuple[float, FixReport] | None:
        """The packet's GPS fix to attach (its start pose added to ``points`` when it is new), or None."""
        if p.fix is None or p.fix.fix_time_s in mate.used_fixes:
            return None
        t_f = p.fix.fix_time_s
        if t_f > t_e + _TIME_EPS_S and t_f < t_s - _TIME_EPS_S:
            points.setdefault(t_f, p.fix.since_fix)
            return (t_f, p.fix)
        if t_f in mate.node_keys or abs(t_f - t_s) < _TIME_EPS_S:
            return (t_f, p.fix)
        self.stats["stale_fix"] += 1
        return None

    def _third_range_points(
        self, mate: _Teammate, p: CoopPacket, t_e: float, t_s: float, points: dict[float, PoseChange]
    ) -> list[tuple[float, float, str, int]]:
        """The ranges j measured from a third vehicle k's transmissions (N > 2) that this vehicle can attach:
        ``(time, 2-D range, k, k's slot)``; j's pose at each is added to ``points`` when it is new.

        Attachable when k's pose at that transmission is a node of this graph (this vehicle decoded that
        packet of k's and has not dropped the pose) and j's pose there is new or already a node. Each range is
        used once, keyed by (j, k's slot): j repeats it until it hears k again.
        """
        out: list[tuple[float, float, str, int]] = []
        for rep in p.teammates:
            if rep.vehicle == self.index or rep.range is None or not 0 <= rep.vehicle < len(self.team):
                continue
            k = self.mates.get(self.team[rep.vehicle])
            slot = rep.range.their_slot
            if k is None or k is mate or (mate.name, slot) in self._third_used:
                continue
            t_r = self.schedule.time_of(slot)
            if t_r not in k.node_keys:
                self.stats["third_range_no_node"] += 1
                continue
            if t_e + _TIME_EPS_S < t_r < t_s - _TIME_EPS_S:
                points.setdefault(t_r, rep.range.since_rx)
            elif not (t_r in mate.node_keys or abs(t_r - t_s) < _TIME_EPS_S):
                self.stats["stale_third_range"] += 1
                continue
            out.append((t_r, rep.range.range_m, k.name, slot))
        return out

    def _add_third_ranges(self, mate: _Teammate, ranges: list[tuple[float, float, str, int]]) -> None:
        """Range factors between teammate j (``mate``) and third vehicles, from :meth:`_third_range_points`."""
        for t_r, r2, name, slot in ranges:
            k = self.mates[name]
            key_j = mate.node_keys.get(t_r)
            key_k = k.node_keys.get(t_r)
            if key_j is None or key_k is None:  # pragma: no cover - both checked when the points were taken
                self.stats["third_range_no_node"] += 1
                continue
            self._add_third_range(mate, key_j, k, key_k, r2, t_r)
            self._third_used.add((mate.name, slot))

    def _add_third_range(self, mate: _Teammate, key_j: int, third: _Teammate, key_k: int, r2: float, t_s: float) -> None:
        """One range between two teammates' poses (j received k's transmission sent at ``t_s``)."""
        tof_m = _TOF_SPEED_MPS * r2 / self.cfg.channel.sound_speed_mps
        noise = gtsam.noiseModel.Isotropic.Sigma(1, math.hypot(self.cfg.channel.range_sigma_m, tof_m))
        self.smoother.add_factor(gtsam.RangeFactorPose2(key_j, key_k, float(r2), noise))
        self.stats["third_ranges"] += 1
        del t_s

    def _add_segments(
        self,
        mate: _Teammate,
        t_e: float,
        tail: tuple[gtsam.Pose2, npt.NDArray[np.float64]],
        points: dict[float, PoseChange],
        t_s: float,
    ) -> None:
        """Consecutive change-in-pose factors from j's newest known pose through the new points to the send pose."""
        segs: list[tuple[float, float, tuple[gtsam.Pose2, npt.NDArray[np.float64]]]] = []
        a_t, a_whole = t_e, tail
        for t_p in sorted(points):
            pc = points[t_p]
            b = (_pose(pc), pc.cov)
            head = subtract_tail(a_whole, b)
            head = (head[0], _floor_psd(head[1], self._nominal(a_t, t_p))[0])
            segs.append((a_t, t_p, head))
            a_t, a_whole = t_p, b
        segs.append((a_t, t_s, a_whole))
        pose = self.smoother.foreign_pose(mate.node_keys[t_e])
        for t_a, t_b, (d, cov) in segs:
            pose = pose.compose(d)
            key_b = self._new_node(mate, t_b, pose)
            noise = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))
            self.smoother.add_factor(gtsam.BetweenFactorPose2(mate.node_keys[t_a], key_b, d, noise))
            mate.segments[(t_a, t_b)] = (d, cov)
            _extend_chains(mate, t_b, (d, cov))

    def _add_ranges(
        self, mate: _Teammate, p: CoopPacket, r3: float, own_depth_m: float, t_s: float,
        attach_range: tuple[float, float, int] | None,
    ) -> None:
        """Ranges: the one I measured from this arrival, and the one j measured from my transmission."""
        sigma_r = self.cfg.channel.range_sigma_m
        k_rx = self._k_at(t_s)
        if math.isfinite(r3):  # none from an off-slot packet
            if k_rx is not None and self.smoother.window_start <= k_rx < self.smoother.num_keyframes:
                r2 = project_range_2d(r3, own_depth_m, p.depth_m)
                self._add_range(mate, k_rx, mate.node_keys[t_s], r2, sigma_r, r3, t_s, t_s)
            else:
                self.stats["range_outside_window"] += 1
        if attach_range is None:
            return
        t_r, r2, my_slot = attach_range
        k_r = self._k_at(self.schedule.time_of(my_slot))
        if k_r is not None and self.smoother.window_start <= k_r < self.smoother.num_keyframes:
            self._add_range(mate, k_r, mate.node_keys[t_r], r2, sigma_r, r2, self._times[k_r - self._odo_from_k], t_r)
            mate.used_ranges.add(my_slot)
        else:
            self.stats["range_outside_window"] += 1

    def _add_range(
        self, mate: _Teammate, k_own: int, key_j: int, r2: float, sigma_r: float, r3: float, t_own: float, t_j: float
    ) -> None:
        tof_m = _TOF_SPEED_MPS * r3 / self.cfg.channel.sound_speed_mps
        noise = gtsam.noiseModel.Isotropic.Sigma(1, math.hypot(sigma_r, tof_m))
        self.smoother.add_factor(gtsam.RangeFactorPose2(self.smoother.key(k_own), key_j, float(r2), noise))
        mate.ranges_drawn.append((t_own, t_j, float(r2)))
        del mate.ranges_drawn[:-200]
        self.stats["ranges"] += 1

    def _update_live(self) -> None:
        live: set[int] = set()
        for mate in self.mates.values():
            live |= set(mate.node_keys.values())
        self.smoother.set_live_foreign(live)

    # ------------------------------------------------------------------------------------ reporting

    def summary(self) -> dict[str, Any]:
        sent = self.sent_bytes
        return {
            "sent": len(sent),
            "received": self.received,
            "max_packet_bytes": max(sent) if sent else 0,
            "mean_packet_bytes": float(np.mean(sent)) if sent else 0.0,
            "factors": dict(self.stats),
        }

    def graph(self) -> tuple[list[str], list[tuple[float, float, float, float]], list[str], list[tuple[float, float, float]]]:
        """Teammates' poses in the graph ``(t, e, n, yaw)`` and the ranges ``(own t, teammate t, r)``, by teammate."""
        names: list[str] = []
        poses: list[tuple[float, float, float, float]] = []
        rnames: list[str] = []
        ranges: list[tuple[float, float, float]] = []
        nodes = self.smoother.foreign_nodes()
        for mate in self.mates.values():
            for t in mate.node_times:
                key = mate.node_keys[t]
                if key in nodes:
                    p = nodes[key]
                    names.append(mate.name)
                    poses.append((t, p.x(), p.y(), p.theta()))
            for r in mate.ranges_drawn:
                rnames.append(mate.name)
                ranges.append(r)
        return names, poses, rnames, ranges

    def segments(self) -> tuple[list[str], list[tuple[float, float]]]:
        """The composed odometry factors between teammates' poses ``(t_a, t_b)``, by teammate (read-only)."""
        names: list[str] = []
        pairs: list[tuple[float, float]] = []
        for mate in self.mates.values():
            for ab in sorted(mate.segments):
                names.append(mate.name)
                pairs.append(ab)
        return names, pairs

