"""The dashboard's state: everything the operator sees, as plain values, updated from decoded messages.

:class:`FleetState` is pure (no I/O, no threads, no clock): the caller passes the wall time where it
matters (acoustic rings). Newest wins for telemetry (a map, graph, plan or status replaces the previous
one and bumps that topic's version, which is what the renderer compares); what is counted (packet fates,
fault answers, liveliness) is accumulated exactly. Histories are bounded: each keeps at most
``history_points`` points, halving its resolution when full.

Not thread-safe: owned by the dashboard's one render thread.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleet.keys import FleetKeys
from fleet.wire.messages import (
    FaultCommand,
    FaultsApplied,
    MapImage,
    PacketEvent,
    Plan,
    PoseGraph,
    Status,
    Truth,
)
from shoreside.scenarios import describe_command, describe_spec
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

__all__ = ["CopyFate", "FleetState", "History", "LinkStats", "Mark", "Ring", "SenderStats", "VehicleState"]

_DELIVERED_FATES = ("delivered", "partial", "range_only")
_SURFACE_MODES = frozenset({"surfacing", "surface"})  # the guidance's phase name, and a short form


class History:
    """A bounded ``(t_s, value)`` series: when full, every other point is dropped (the resolution halves)."""

    def __init__(self, max_points: int = 2000) -> None:
        self.max_points = max(4, max_points)
        self.t_s: list[float] = []
        self.values: list[float] = []
        self._stride = 1
        self._seen = 0

    def add(self, t_s: float, value: float) -> None:
        if self.t_s and t_s <= self.t_s[-1]:
            if t_s == self.t_s[-1]:
                self.values[-1] = value
            return
        self._seen += 1
        if self._seen % self._stride:
            return
        self.t_s.append(t_s)
        self.values.append(value)
        if len(self.t_s) > self.max_points:
            self.t_s = self.t_s[::2]
            self.values = self.values[::2]
            self._stride *= 2

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class VehicleState:
    """What the dashboard knows of one vehicle."""

    name: str
    map: MapImage | None = None
    graph: PoseGraph | None = None
    plan: Plan | None = None
    status: Status | None = None
    truth: Truth | None = None
    versions: Counter[str] = field(default_factory=Counter)
    alive: bool = False
    coverage: History = field(default_factory=History)
    cov_trace: History = field(default_factory=History)
    true_track: list[tuple[float, float]] = field(default_factory=list)
    surfacings: list[tuple[float, float, float]] = field(default_factory=list)
    truth_map: TruthCoverage | None = None
    workspace: Workspace | None = None
    # The sonar's recording flag from the statuses (t_s, recording), and the true segments waiting for a
    # status at or after their end, once the vehicle says whether it records (Status.recording not None).
    recording_t_s: list[float] = field(default_factory=list)
    recording: list[bool] = field(default_factory=list)
    pending_truth: deque[tuple[Truth, Truth]] = field(default_factory=lambda: deque(maxlen=4096))

    def recording_known(self) -> bool:
        return bool(self.recording_t_s)

    def position(self) -> tuple[float, float, float] | None:
        """``(east_m, north_m, heading_rad)``: the truth when known (sim), else the vehicle's estimate."""
        if self.truth is not None:
            return (self.truth.east_m, self.truth.north_m, self.truth.heading_rad)
        if self.status is not None:
            return (self.status.east_m, self.status.north_m, self.status.heading_rad)
        return None

    def estimate(self) -> tuple[float, float, float] | None:
        if self.status is not None:
            return (self.status.east_m, self.status.north_m, self.status.heading_rad)
        return None


@dataclass
class LinkStats:
    """The fates of the copies on one directed link, and the size of its packets."""

    sender: str
    receiver: str
    fates: Counter[str] = field(default_factory=Counter)
    drop_reasons: Counter[str] = field(default_factory=Counter)

    @property
    def delivered(self) -> int:
        return self.fates["delivered"]

    @property
    def dropped(self) -> int:
        return self.fates["dropped"]

    @property
    def total(self) -> int:
        return sum(self.fates.values())


@dataclass
class SenderStats:
    """One sender's transmissions: count, bytes and the modem rate of the last one."""

    accepted: int = 0
    refused: Counter[str] = field(default_factory=Counter)
    bytes_total: int = 0
    max_bytes: int = 0
    last_bytes: int = 0
    rate: int = 0


@dataclass(frozen=True, slots=True)
class Ring:
    """One transmission's wavefront: from ``origin`` at ``send_time_s``, out to ``max_radius_m``."""

    packet_id: int
    sender: str
    origin_east_m: float
    origin_north_m: float
    send_time_s: float
    seen_wall_s: float
    max_radius_m: float


@dataclass(frozen=True, slots=True)
class Mark:
    """A reception or a drop at the receiver."""

    packet_id: int
    sender: str
    receiver: str
    fate: str
    reason: str | None
    east_m: float
    north_m: float
    t_s: float
    seen_wall_s: float
    sender_east_m: float | None = None
    sender_north_m: float | None = None


@dataclass(frozen=True, slots=True)
class CopyFate:
    """The fate of one copy, kept per link to colour the range factors of the pose graph."""

    send_time_s: float
    fate: str
    reason: str | None
    sender_en_m: tuple[float, float] | None
    receiver_en_m: tuple[float, float] | None


class FleetState:
    """The dashboard's model of the fleet (see the module docstring).

    Args:
        keys: The fleet's key expressions (to parse liveliness keys).
        vehicles: The configured vehicles, in order (others are added when they first report).
        workspaces: Each vehicle's workspace (for the ground-truth map and the view).
        curve: The sensor's lateral range curve (for the ground-truth map); None: no truth map.
        w_th: Coverage threshold of the truth map.
        time_scale: Mission seconds per wall second (to extrapolate the mission time between messages).
        sound_speed_mps: For the acoustic rings.
        max_range_m: The acoustic horizon (largest ring).
        history_points: Points kept per plotted history.
        event_log_size: Lines kept in the event list.
    """

    def __init__(
        self,
        *,
        keys: FleetKeys,
        vehicles: Sequence[str] = (),
        workspaces: Mapping[str, Workspace] | None = None,
        curve: SensorCurve | None = None,
        w_th: float = 0.95,
        time_scale: float = 1.0,
        sound_speed_mps: float = 1500.0,
        max_range_m: float = 3000.0,
        history_points: int = 2000,
        event_log_size: int = 400,
        ring_capacity: int = 64,
        mark_capacity: int = 128,
    ) -> None:
        self.keys = keys
        self.curve = curve
        self.w_th = w_th
        self.time_scale = time_scale
        self.sound_speed_mps = sound_speed_mps
        self.max_range_m = max_range_m
        self.history_points = history_points
        self._workspaces = dict(workspaces or {})
        self.vehicles: dict[str, VehicleState] = {}
        for v in vehicles:
            self.vehicle(v)
        self.links: dict[tuple[str, str], LinkStats] = {}
        self.copies: dict[tuple[str, str], deque[CopyFate]] = {}
        self.senders: dict[str, SenderStats] = {}
        self.rings: deque[Ring] = deque(maxlen=ring_capacity)
        self.marks: deque[Mark] = deque(maxlen=mark_capacity)
        self.events: deque[tuple[float, str]] = deque(maxlen=event_log_size)
        self.faults: FaultsApplied | None = None
        self.faults_version = 0
        self.pending_requests: dict[str, str] = {}
        self.alive: dict[str, set[str]] = {}
        self.mission_time_s = 0.0
        self._mission_time_wall_s: float | None = None
        self.events_total = 0
        self.mission_done = False
        self.summary: dict[str, Any] | None = None
        self.version = 0

    # ------------------------------------------------------------------------------------ vehicles

    def vehicle(self, name: str) -> VehicleState:
        v = self.vehicles.get(name)
        if v is None:
            v = VehicleState(
                name=name, coverage=History(self.history_points), cov_trace=History(self.history_points)
            )
            ws = self._workspaces.get(name)
            v.workspace = ws
            if ws is not None and self.curve is not None:
                v.truth_map = TruthCoverage(self.curve, ws, self.w_th)
            self.vehicles[name] = v
        return v

    def _advance_time(self, t_s: float, wall_s: float) -> None:
        if math.isfinite(t_s) and t_s >= self.mission_time_s:
            self.mission_time_s = t_s
            self._mission_time_wall_s = wall_s

    def now_s(self, wall_s: float) -> float:
        """The mission time now: the latest one reported, carried on at the time scale for at most 5 wall s."""
        if self._mission_time_wall_s is None:
            return self.mission_time_s
        return self.mission_time_s + min(max(wall_s - self._mission_time_wall_s, 0.0), 5.0) * self.time_scale

    def log(self, t_s: float, text: str) -> None:
        self.events.append((t_s, text))
        self.version += 1

    # ------------------------------------------------------------------------------------ ingest

    def ingest(self, msg: Any, wall_s: float) -> None:
        """Apply one decoded message (any other type is ignored)."""
        if isinstance(msg, MapImage):
            self._on_map(msg, wall_s)
        elif isinstance(msg, Status):
            self._on_status(msg, wall_s)
        elif isinstance(msg, PoseGraph):
            v = self.vehicle(msg.vehicle)
            v.graph = msg
            v.versions["graph"] += 1
            self._advance_time(msg.t_s, wall_s)
        elif isinstance(msg, Plan):
            v = self.vehicle(msg.vehicle)
            v.plan = msg
            v.versions["plan"] += 1
            self._advance_time(msg.t_s, wall_s)
        elif isinstance(msg, Truth):
            self._on_truth(msg, wall_s)
        elif isinstance(msg, PacketEvent):
            self._on_packet(msg, wall_s)
        elif isinstance(msg, FaultsApplied):
            self._on_faults(msg)
        else:
            return
        self.version += 1

    def _on_map(self, msg: MapImage, wall_s: float) -> None:
        v = self.vehicle(msg.vehicle)
        if v.map is not None and msg.t_s < v.map.t_s:
            return  # an older copy (a catch-up reply racing a live update): newest wins
        v.map = msg
        v.versions["map"] += 1
        v.coverage.add(msg.t_s, msg.covered_fraction)
        self._advance_time(msg.t_s, wall_s)

    def _on_status(self, msg: Status, wall_s: float) -> None:
        v = self.vehicle(msg.vehicle)
        prev = v.status
        if prev is not None and msg.t_s < prev.t_s:
            return
        v.status = msg
        v.versions["status"] += 1
        if msg.recording is not None and (not v.recording_t_s or msg.t_s > v.recording_t_s[-1]):
            v.recording_t_s.append(msg.t_s)
            v.recording.append(msg.recording)
            self._resolve_truth(v)
        v.cov_trace.add(msg.t_s, float(np.trace(msg.cov_xy_m2)))
        if v.map is None:
            v.coverage.add(msg.t_s, msg.covered_fraction)
        if msg.mode in _SURFACE_MODES and (prev is None or prev.mode not in _SURFACE_MODES):
            v.surfacings.append((msg.t_s, msg.east_m, msg.north_m))
            del v.surfacings[:-200]
            self.log(msg.t_s, f"{msg.vehicle} surfaced at ({msg.east_m:.0f}, {msg.north_m:.0f}) m")
        if msg.done and (prev is None or not prev.done):
            self.log(msg.t_s, f"{msg.vehicle} finished: covered {msg.covered_fraction:.3f}, path {msg.path_length_m:.0f} m")
        self._advance_time(msg.t_s, wall_s)
        self._check_done()

    def _on_truth(self, msg: Truth, wall_s: float) -> None:
        v = self.vehicle(msg.vehicle)
        prev = v.truth
        if prev is not None and msg.t_s <= prev.t_s:
            return
        v.truth = msg
        v.versions["truth"] += 1
        if not v.true_track or math.hypot(msg.east_m - v.true_track[-1][0], msg.north_m - v.true_track[-1][1]) >= 2.0:
            v.true_track.append((msg.east_m, msg.north_m))
            if len(v.true_track) > 2 * self.history_points:
                v.true_track = v.true_track[::2]
        if prev is not None and v.truth_map is not None and msg.t_s - prev.t_s <= 30.0:
            if v.recording_known():
                v.pending_truth.append((prev, msg))  # bounded: with no status for long, the oldest go
                self._resolve_truth(v)
            else:
                self._credit_truth(v, prev, msg, recording=None)
        self._advance_time(msg.t_s, wall_s)

    def _credit_truth(self, v: VehicleState, a: Truth, b: Truth, *, recording: bool | None) -> None:
        """Credit the true swath from ``a`` to ``b`` to the truth map when the sonar recorded over it.

        ``recording`` None (the vehicle does not say): where both ends lie in the workspace (turns are
        flown outside it, and the sonar's data in turns is unusable).
        """
        tm, ws = v.truth_map, v.workspace
        if tm is None or ws is None:
            return
        if recording is None:
            inside = ws.contains(np.array([a.east_m, b.east_m]), np.array([a.north_m, b.north_m]))
            recording = bool(np.all(inside))
        if recording:
            tm.record_segment(a.east_m, a.north_m, a.heading_rad, b.east_m, b.north_m, b.heading_rad)
            v.versions["truth_map"] += 1

    def _resolve_truth(self, v: VehicleState) -> None:
        """Credit the waiting true segments that a status at or after their end now covers: a segment
        counts as recorded when the vehicle's last status at or before its start and its first status at
        or after its end both said recording (a status tells the interval that starts at its time; the
        turns between legs, where it changes, are flown outside the workspace)."""
        times = v.recording_t_s
        while v.pending_truth and times and times[-1] >= v.pending_truth[0][1].t_s - 1e-9:
            a, b = v.pending_truth.popleft()
            i = bisect.bisect_right(times, a.t_s + 1e-9) - 1
            j = bisect.bisect_left(times, b.t_s - 1e-9)
            self._credit_truth(v, a, b, recording=i >= 0 and v.recording[i] and v.recording[j])
        if len(times) > 512:  # what the waiting segments still need: the statuses from their start on
            keep_from = v.pending_truth[0][0].t_s if v.pending_truth else times[-1]
            cut = max(0, min(bisect.bisect_right(times, keep_from) - 1, len(times) - 2))
            del times[:cut], v.recording[:cut]

    def _on_packet(self, ev: PacketEvent, wall_s: float) -> None:
        self.events_total += 1
        self._advance_time(ev.published_s, wall_s)
        if ev.kind == "tx":
            s = self.senders.setdefault(ev.sender, SenderStats())
            if ev.fate == "accepted":
                s.accepted += 1
                s.bytes_total += ev.n_bytes
                s.max_bytes = max(s.max_bytes, ev.n_bytes)
                s.last_bytes = ev.n_bytes
                s.rate = ev.rate
                pos = self.vehicle(ev.sender).position()
                if pos is not None:
                    far = [
                        math.hypot(p[0] - pos[0], p[1] - pos[1])
                        for name, other in self.vehicles.items()
                        if name != ev.sender and (p := other.position()) is not None
                    ]
                    radius = min(max(far, default=self.max_range_m) * 1.05 + 10.0, self.max_range_m)
                    self.rings.append(
                        Ring(ev.packet_id, ev.sender, pos[0], pos[1], ev.send_time_s, wall_s, radius)
                    )
            else:
                s.refused[ev.reason or "refused"] += 1
                self.log(ev.published_s, f"{ev.sender} transmission {ev.packet_id} refused: {ev.reason}")
            return
        receiver = ev.receiver or "?"
        link = self.links.get((ev.sender, receiver))
        if link is None:
            link = self.links[(ev.sender, receiver)] = LinkStats(ev.sender, receiver)
        link.fates[ev.fate] += 1
        if ev.fate == "dropped":
            link.drop_reasons[ev.reason or "unknown"] += 1
            self.log(ev.published_s, f"{ev.sender} -> {receiver} packet {ev.packet_id} dropped: {ev.reason}")
        elif ev.fate != "delivered":
            link.drop_reasons[ev.reason or ev.fate] += 1
        pos = self.vehicle(receiver).position()
        spos = self.vehicle(ev.sender).position()
        copies = self.copies.get((ev.sender, receiver))
        if copies is None:
            copies = self.copies[(ev.sender, receiver)] = deque(maxlen=500)
        copies.append(
            CopyFate(
                ev.send_time_s,
                ev.fate,
                ev.reason,
                None if spos is None else (spos[0], spos[1]),
                None if pos is None else (pos[0], pos[1]),
            )
        )
        if pos is not None:
            t = ev.due_time_s if ev.due_time_s is not None else ev.published_s
            self.marks.append(
                Mark(
                    ev.packet_id, ev.sender, receiver, ev.fate, ev.reason, pos[0], pos[1], t, wall_s,
                    None if spos is None else spos[0], None if spos is None else spos[1],
                )
            )

    def _on_faults(self, msg: FaultsApplied) -> None:
        self.faults = msg
        self.faults_version += 1
        asked = self.pending_requests.pop(msg.request_id, None)
        what = f" ({asked})" if asked else ""
        if msg.ok:
            active = "; ".join(describe_spec(s) for s in msg.active) or "no faults"
            self.log(msg.applied_at_s, f"emulator applied {msg.request_id or 'state'}{what}: {active}")
        else:
            self.log(msg.applied_at_s, f"emulator refused {msg.request_id}{what}: {msg.error}")

    def requested(self, cmd: FaultCommand) -> None:
        """The console sent ``cmd`` (logged; the emulator's answer is logged when it comes)."""
        text = describe_command(cmd)
        self.pending_requests[cmd.request_id] = text
        if len(self.pending_requests) > 256:  # answers that never came
            self.pending_requests.pop(next(iter(self.pending_requests)))
        self.log(self.mission_time_s, f"requested {cmd.request_id}: {text}")

    def on_alive(self, key: str, joined: bool) -> None:
        """A liveliness token ``alive/<role>/<name>`` joined or left."""
        prefix = self.keys.root + "/alive/"
        if not key.startswith(prefix):
            return
        parts = key[len(prefix) :].split("/")
        if len(parts) != 2:
            return
        role, name = parts
        members = self.alive.setdefault(role, set())
        if joined:
            members.add(name)
        else:
            members.discard(name)
        if role == "agent":
            self.vehicle(name).alive = joined
        self.log(self.mission_time_s, f"{role} {name} {'joined' if joined else 'left'}")

    # ------------------------------------------------------------------------------------ derived

    def _check_done(self) -> None:
        vs = [v for v in self.vehicles.values() if v.status is not None]
        if self.mission_done or not vs or len(vs) < len(self.vehicles):
            return
        if all(v.status is not None and v.status.done for v in vs):
            self.mission_done = True
            self.summary = self.mission_summary()
            self.log(self.mission_time_s, "mission complete")

    def mission_summary(self) -> dict[str, Any]:
        """Per vehicle: completion, path, duration, packets; per link: fates."""
        out: dict[str, Any] = {"mission_time_s": self.mission_time_s, "vehicles": {}, "links": {}}
        for name, v in self.vehicles.items():
            s = v.status
            tm = v.truth_map
            out["vehicles"][name] = {
                "covered_fraction": None if s is None else s.covered_fraction,
                "truth_covered_fraction": None if tm is None else tm.fraction_covered(),
                "path_length_m": None if s is None else s.path_length_m,
                "duration_s": None if s is None else s.t_s,
                "acomms_sent": None if s is None else s.acomms_sent,
                "acomms_received": None if s is None else s.acomms_received,
                "done": bool(s is not None and s.done),
            }
        for (a, b), link in sorted(self.links.items()):
            out["links"][f"{a}->{b}"] = dict(link.fates)
        return out

    def copy_fate(self, sender: str, receiver: str, send_time_s: float, tol_s: float = 1.5) -> str | None:
        """The fate of the copy from ``sender`` to ``receiver`` sent nearest ``send_time_s`` (within ``tol_s``)."""
        best: tuple[float, str] | None = None
        for c in self.copies.get((sender, receiver), ()):
            d = abs(c.send_time_s - send_time_s)
            if d <= tol_s and (best is None or d < best[0]):
                best = (d, c.fate)
        return None if best is None else best[1]

    def delivered_total(self) -> int:
        return sum(sum(link.fates[f] for f in _DELIVERED_FATES) for link in self.links.values())

    def ring_radius_m(self, ring: Ring, wall_s: float, *, min_display_s: float = 2.0) -> float:
        """The wavefront's radius now, m: c × elapsed mission time, slowed down so that it takes at least
        ``min_display_s`` wall seconds to reach its largest radius (at a time scale of 10 the real one
        crosses a workspace in a few hundredths of a second)."""
        elapsed_wall = max(wall_s - ring.seen_wall_s, 0.0)
        speed = min(self.sound_speed_mps * self.time_scale, ring.max_radius_m / min_display_s)
        return elapsed_wall * speed

    def expire(self, wall_s: float, *, mark_s: float = 6.0, min_display_s: float = 2.0) -> None:
        """Forget rings past their largest radius and marks older than ``mark_s`` wall seconds."""
        while self.rings and self.ring_radius_m(self.rings[0], wall_s, min_display_s=min_display_s) > self.rings[0].max_radius_m:
            self.rings.popleft()
        while self.marks and wall_s - self.marks[0].seen_wall_s > mark_s:
            self.marks.popleft()
