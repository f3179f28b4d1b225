"""Mission configuration: frozen, keyword-only dataclasses loaded from TOML.

Every section is a dataclass whose fields carry units in their names. :func:`load_config` reads a TOML file,
applies ``--set key=value`` overrides, rejects unknown keys and validates every value; any problem is one
:class:`~fleet.errors.ConfigError` whose message names the key, the value and what was expected, for
example ``coverage.levels must be an integer >= 16, got 4``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from fleet.errors import ConfigError
from fleet.mavlink.config import MavlinkDriverConfig

__all__ = [
    "ChannelConfig",
    "Config",
    "CoverageConfig",
    "CriterionKind",
    "CurrentConfig",
    "EstimatorConfig",
    "JournalConfig",
    "MissionConfig",
    "NoiseConfig",
    "PlannerConfig",
    "RuntimeConfig",
    "SensorConfig",
    "VehicleConfig",
    "load_config",
    "parse_override",
    "parse_polygon",
]

PlannerKind = Literal["adaptive", "zero-error", "worst-case"]
PassCredit = Literal["per-pass", "per-sample"]
CriterionKind = Literal["strict", "paper"]
LossModelKind = Literal["none", "bernoulli", "gilbert", "field"]
DriverKind = Literal["sim", "mavlink"]
SecurityKind = Literal["mtls", "none"]


def parse_polygon(text: str, *, key: str = "workspace") -> tuple[tuple[float, float], ...]:
    """Parse a MOOS polygon string ``x1,y1:x2,y2:...`` (metres, x east, y north)."""
    points: list[tuple[float, float]] = []
    for chunk in text.strip().strip('"').split(":"):
        if not chunk.strip():
            continue
        parts = chunk.split(",")
        if len(parts) != 2:
            raise ConfigError(f"{key} point {chunk!r} must be 'x,y', in {text!r}")
        try:
            points.append((float(parts[0]), float(parts[1])))
        except ValueError as exc:
            raise ConfigError(f"{key} point {chunk!r} is not numeric, in {text!r}") from exc
    return tuple(points)


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    """What to run: the seed, the planner, and the time limits."""

    name: str = "survey"
    seed: int = 1
    planner: PlannerKind = "adaptive"
    max_duration_s: float = 20000.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.max_duration_s > 0:
            yield "max_duration_s", self.max_duration_s, "a duration > 0"


@dataclass(frozen=True, kw_only=True)
class SensorConfig:
    """The side-scan sonar's lateral range curve P(y): from a CSV, or parametric."""

    model: Literal["csv", "parametric"] = "csv"
    csv_path: str = "field_lateral_range.csv"  # a path from the config file, or a built-in curve
    nadir_confidence: float = 0.79
    plateau_confidence: float = 0.995
    plateau_start_m: float = 2.0
    plateau_end_m: float = 21.0
    fade_end_m: float = 30.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        for name in ("nadir_confidence", "plateau_confidence"):
            v = getattr(self, name)
            if not 0.5 <= v <= 1.0:
                yield name, v, "a confidence in [0.5, 1]"
        if not 0.0 <= self.plateau_start_m < self.plateau_end_m < self.fade_end_m:
            yield "plateau_end_m", self.plateau_end_m, "0 <= plateau_start_m < plateau_end_m < fade_end_m"


@dataclass(frozen=True, kw_only=True)
class CoverageConfig:
    """The probabilistic coverage map and its completion criterion.

    ``criterion`` picks the guarantee and, with it, the planners' spacing rule:

    * ``strict`` (the default): a cell is covered when P(W >= w_th) >= P2, the survey is complete when more
      than a fraction P1 of the cells are; the planners space their tracks with the Theorem 1 credit and
      leave every nadir for a neighbouring pass (:mod:`vehicle_agent.spacing`).
    * ``paper``: what the field trial's code did: the survey is complete when the grid mean of each cell's
      mean confidence reaches ``completion_value``; the planners place each track at the effective sensor
      range (``effective_range_threshold``) beyond the edge of the cells whose mean confidence reaches
      ``completion_value`` (:mod:`vehicle_agent.effective_range`). The nadir is not part of that range.
    """

    cell_m: float = 1.0
    levels: int = 64
    w_th: float = 0.95
    p2: float = 0.5
    p1: float = 0.99
    pass_credit: PassCredit = "per-pass"
    sample_step_m: float = 0.5
    tile_cells: int = 32
    # After a global update (per-pass crediting), recompute only the cells of segments whose poses moved
    # (position, or yaw at the swath edge) or whose position sigma changed by more than this (m); 0 = every
    # change counts (the same map as a full recompute).
    recompute_tolerance_m: float = 0.0
    criterion: CriterionKind = "strict"
    completion_value: float = 0.99  # paper: the grid mean of mean confidence that completes the survey
    effective_range_threshold: float = 0.95  # paper: the expected confidence an offset must exceed

    def is_complete(self, fraction_covered: float, mean_confidence: float) -> bool:
        """The survey's completion test under ``criterion`` (see the class docstring)."""
        if self.criterion == "paper":
            return mean_confidence >= self.completion_value
        return fraction_covered > self.p1

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.cell_m > 0:
            yield "cell_m", self.cell_m, "a cell size > 0"
        if not 0.0 <= self.recompute_tolerance_m <= 1.0:
            yield "recompute_tolerance_m", self.recompute_tolerance_m, "a distance in [0, 1] m"
        if not 16 <= self.levels <= 1024:
            yield "levels", self.levels, "an integer in [16, 1024]"
        if not 0.5 < self.w_th <= 1.0:
            yield "w_th", self.w_th, "a confidence in (0.5, 1]"
        for name in ("p1", "p2"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                yield name, v, "a probability in (0, 1]"
        if not self.sample_step_m > 0:
            yield "sample_step_m", self.sample_step_m, "a step > 0"
        if not 4 <= self.tile_cells <= 512:
            yield "tile_cells", self.tile_cells, "an integer in [4, 512]"
        for name in ("completion_value", "effective_range_threshold"):
            v = getattr(self, name)
            if not 0.5 < v < 1.0:
                yield name, v, "a confidence in (0.5, 1)"


@dataclass(frozen=True, kw_only=True)
class NoiseConfig:
    """Sensor noise of the simulated vehicle, also the estimator's noise model."""

    dvl_sigma_mps: float = 0.02
    heading_rw_sigma_deg_per_sqrt_s: float = 0.06
    gps_sigma_m: float = 1.7
    depth_sigma_m: float = 0.1

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not v > 0:
                yield f.name, v, "a standard deviation > 0"


@dataclass(frozen=True, kw_only=True)
class CurrentConfig:
    """Ocean current: a Gauss–Markov process around a mean (x east, y north)."""

    mean_east_mps: float = 0.1
    mean_north_mps: float = 0.05
    sigma_mps: float = 0.2
    tau_s: float = 600.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if self.sigma_mps < 0:
            yield "sigma_mps", self.sigma_mps, "a standard deviation >= 0"
        if not self.tau_s > 0:
            yield "tau_s", self.tau_s, "a correlation time > 0"


@dataclass(frozen=True, kw_only=True)
class EstimatorConfig:
    """The trajectory smoother and its adaptive sliding window."""

    keyframe_s: float = 1.0
    window_epsilon_nats: float = 0.02
    prior_sigma_m: float = 1.0
    prior_sigma_deg: float = 2.0
    full_batch: bool = False
    max_contact_age_s: float = 300.0
    # The most keyframes the window holds, whatever the channel does (none of its contact points, no GPS):
    # beyond it the oldest are marginalised, an eighth of the cap at a time. Ignored with full_batch.
    max_window_keyframes: int = 1800

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.max_contact_age_s > 0:
            yield "max_contact_age_s", self.max_contact_age_s, "a duration > 0"
        if not (isinstance(self.max_window_keyframes, int) and self.max_window_keyframes >= 16):
            yield "max_window_keyframes", self.max_window_keyframes, "an integer >= 16"
        if not 0.05 <= self.keyframe_s <= 60:
            yield "keyframe_s", self.keyframe_s, "a keyframe interval in [0.05, 60] s"
        if not self.window_epsilon_nats > 0:
            yield "window_epsilon_nats", self.window_epsilon_nats, "an information threshold > 0"
        for name in ("prior_sigma_m", "prior_sigma_deg"):
            if not getattr(self, name) > 0:
                yield name, getattr(self, name), "a standard deviation > 0"


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Boustrophedon survey planning and line-of-sight guidance."""

    track_heading_deg: float = 0.0
    eta_m: float = 1.0
    turn_margin_m: float = 15.0
    surface_every_tracks: int = 1
    surface_duration_s: float = 20.0
    gps_fix_interval_s: float = 5.0
    # worst-case lawnmower only: its planning sigma (m). Unset (the default): derived from the mission, the
    # largest cross-track sigma a vehicle can have under its rules (vehicle_agent.sigma_bound); set: an
    # override for experiments
    worst_case_sigma_m: float | None = None
    lookahead_m: float = 8.0
    max_completion_legs: int = 20  # adaptive only: completion legs after the boustrophedon (0 = none)
    # adaptive only: the P2 a leg is planned for at cells only it will cover (no flown leg reaches them on
    # either side: the near edge, the first leg's nadir); at or below coverage.p2 it is the paper's rule
    single_pass_p2: float = 0.9
    # adaptive only: surface for GPS fixes before a leg whose predicted cross-track sigma would exceed this
    # (m) without them; 0 = never on demand (surface_every_tracks still applies)
    surface_above_sigma_m: float = 0.0
    # every planner's spacing rule: credit every pass on both sides of its nadir (not only behind it), and
    # keep a pass where the previous one's far side covers its nadir when that costs at most two nadir gaps
    # of offset (passes in pairs; the lawnmowers' fixed tracks too). Off by default: see docs/results.md
    credit_ahead: bool = False
    # adaptive only: when one leg can cover what is left (both sides credited), fly it as the last one
    finishing_leg: bool = False

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.surface_above_sigma_m >= 0.0:
            yield "surface_above_sigma_m", self.surface_above_sigma_m, "a sigma in metres >= 0 (0 = never)"
        if not 0.0 < self.single_pass_p2 < 1.0:
            yield "single_pass_p2", self.single_pass_p2, "a probability in (0, 1)"
        if self.max_completion_legs < 0:
            yield "max_completion_legs", self.max_completion_legs, "an integer >= 0 (0 = none)"
        if self.eta_m < 0:
            yield "eta_m", self.eta_m, "a tracking bound >= 0"
        if not self.turn_margin_m > 0:
            yield "turn_margin_m", self.turn_margin_m, "a distance > 0"
        if self.surface_every_tracks < 0:
            yield "surface_every_tracks", self.surface_every_tracks, "an integer >= 0 (0 = never)"
        if not self.gps_fix_interval_s > 0:
            yield "gps_fix_interval_s", self.gps_fix_interval_s, "an interval > 0"
        if self.surface_duration_s < 0:
            yield "surface_duration_s", self.surface_duration_s, "a duration >= 0"
        if self.worst_case_sigma_m is not None and self.worst_case_sigma_m < 0:
            yield "worst_case_sigma_m", self.worst_case_sigma_m, "a standard deviation >= 0"
        if not self.lookahead_m > 0:
            yield "lookahead_m", self.lookahead_m, "a distance > 0"


@dataclass(frozen=True, kw_only=True)
class ChannelConfig:
    """The acoustic channel between vehicles (the ``[channel]`` table), applied by the channel emulator.

    Attributes:
        comms: False: vehicles never transmit (the planner baselines "without communication").
        sound_speed_mps: iso-velocity sound speed, m/s.
        range_sigma_m: one-way-travel-time ranging noise, m.
        rate: WHOI Micro-Modem rate of every transmission (0: 1 x 32 B; 1, 2: 3 x 64 B; 3, 4: 2 x 256 B;
            5: 8 x 256 B).
        overhead_s: time on the water per packet besides the payload (preamble, detection), s.
        tdma_slot_s: TDMA slot length, s; vehicles own slots in the order of ``[vehicles]``.
        guard_s: end of each slot kept free for propagation, s.
        max_range_m: acoustic horizon, m.
        loss_model: default loss of every link: ``none``, ``bernoulli``, ``gilbert`` (bursty) or ``field``
            (the trial's taxonomy: sync loss, complete loss with a range, per-frame loss).
        loss_probability: probability that a packet's payload is lost, in [0, 1].
        burst_packets: mean burst length of the ``gilbert`` model, packets.
    """

    comms: bool = True
    sound_speed_mps: float = 1500.0
    range_sigma_m: float = 3.0
    rate: int = 1
    overhead_s: float = 1.0
    tdma_slot_s: float = 10.0
    guard_s: float = 3.0
    max_range_m: float = 10000.0
    loss_model: LossModelKind = "field"
    loss_probability: float = 0.2
    burst_packets: float = 4.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not 1000.0 <= self.sound_speed_mps <= 2000.0:
            yield "sound_speed_mps", self.sound_speed_mps, "a sound speed in [1000, 2000] m/s"
        if not self.range_sigma_m >= 0:
            yield "range_sigma_m", self.range_sigma_m, "a standard deviation >= 0"
        if not 0 <= self.rate <= 5:
            yield "rate", self.rate, "a modem rate in [0, 5]"
        if not self.overhead_s >= 0:
            yield "overhead_s", self.overhead_s, "a duration >= 0"
        if not self.tdma_slot_s > 0:
            yield "tdma_slot_s", self.tdma_slot_s, "a slot length > 0"
        if not 0 <= self.guard_s < self.tdma_slot_s:
            yield "guard_s", self.guard_s, "a guard time in [0, tdma_slot_s)"
        if not self.max_range_m > 0:
            yield "max_range_m", self.max_range_m, "a range > 0"
        if not 0.0 <= self.loss_probability <= 1.0:
            yield "loss_probability", self.loss_probability, "a probability in [0, 1]"
        if not self.burst_packets >= 1.0:
            yield "burst_packets", self.burst_packets, "a burst length >= 1 packet"


@dataclass(frozen=True, kw_only=True)
class RuntimeConfig:
    """How the distributed fleet runs (the ``[runtime]`` table): endpoints, time scale, telemetry rates.

    Attributes:
        fleet_id: key-expression namespace of this fleet (``fleet/<fleet_id>/...``).
        router_listen: where the channel emulator's embedded Zenoh router listens.
        router_connect: where agents, simulator and dashboard connect (default: ``router_listen``).
        time_scale: mission seconds per wall second (simulated fleets only; a real vehicle runs at 1).
        dashboard_host, dashboard_port: where the dashboard serves the browser.
        map_rate_hz, graph_rate_hz, status_rate_hz: highest telemetry rates per vehicle, per wall second.
        shared_memory: Zenoh shared memory between processes on one machine.
        link_lease_ms: how long a silent Zenoh link to the router lives, wall ms (Zenoh's default 10 s): a
            host out of reach is noticed after it, its liveliness tokens lapse, and it reconnects afresh.
        security: ``"mtls"``: every Zenoh link is mutual TLS and the router's access control knows each
            process by its certificate (docs/security.md); ``"none"``: plain TCP, anyone who reaches the
            router may read and publish almost everything (asked for by name; every process warns).
        credentials: folder of this host's credentials (``fleet keys init``), relative to the config
            file; ``--credentials`` / ``FLEET_CREDENTIALS`` override it. Empty: ``fleet up`` makes
            throwaway ones in its output folder.
        operators: the operator identities: the only ones that may change the channel (fault commands).
        revoked: identities whose certificates the router no longer honours (see docs/security.md).
        dashboard_operator: the operator the dashboard's fault console acts as (default the first one).
        dashboard_password: the operator's password for a dashboard bound to another address than
            loopback (``FLEET_DASHBOARD_PASSWORD`` overrides it; empty: a token printed at start).
        dashboard_certificate, dashboard_private_key: PEM files to serve the dashboard over HTTPS,
            relative to the config file (both or neither).
    """

    fleet_id: str = "default"
    router_listen: str = "tls/127.0.0.1:7447"
    router_connect: str = ""
    time_scale: float = 10.0
    dashboard_host: str = "127.0.0.1"
    dashboard_port: int = 8080
    map_rate_hz: float = 1.0
    graph_rate_hz: float = 1.0
    status_rate_hz: float = 2.0
    shared_memory: bool = False
    link_lease_ms: int = 10_000
    security: SecurityKind = "mtls"
    credentials: str = ""
    operators: tuple[str, ...] = ("operator",)
    revoked: tuple[str, ...] = ()
    dashboard_operator: str = ""
    dashboard_password: str = ""
    dashboard_certificate: str = ""
    dashboard_private_key: str = ""

    @property
    def console_operator(self) -> str:
        """The operator identity the dashboard's fault console acts as."""
        return self.dashboard_operator or self.operators[0]

    @property
    def connect_endpoint(self) -> str:
        return self.router_connect or self.router_listen

    def problems(self) -> Iterator[tuple[str, Any, str]]:


        if not re.match(r"^[A-Za-z0-9_-]{1,64}$", self.fleet_id):
            yield "fleet_id", self.fleet_id, "1-64 letters, digits, '_' or '-'"
        scheme = "tls" if self.security == "mtls" else "tcp"
        for name in ("router_listen", "router_connect"):
            v = getattr(self, name)
            if (v or name == "router_listen") and not re.match(r"^(tcp|udp|tls|quic)/[^:/]+:[0-9]{1,5}$", v):
                yield name, v, f"a Zenoh endpoint such as {scheme}/127.0.0.1:7447"
            elif v and (self.security == "mtls") != v.startswith("tls/"):
                yield name, v, (f'a {scheme}/HOST:PORT endpoint with security = "{self.security}"'
                                + (' (or security = "none" for plain TCP)' if self.security == "mtls" else ""))
        yield from self._security_problems()
        if not 0 < self.time_scale <= 1000:
            yield "time_scale", self.time_scale, "a time scale in (0, 1000]"
        if not 500 <= self.link_lease_ms <= 600_000:
            yield "link_lease_ms", self.link_lease_ms, "a lease in [500, 600000] ms"
        if not 0 <= self.dashboard_port <= 65535:
            yield "dashboard_port", self.dashboard_port, "a TCP port in [0, 65535] (0: any free port)"
        for name in ("map_rate_hz", "graph_rate_hz", "status_rate_hz"):
            v = getattr(self, name)
            if not 0 < v <= 50:
                yield name, v, "a rate in (0, 50] Hz"

    def _security_problems(self) -> Iterator[tuple[str, Any, str]]:
        name_re = r"^[A-Za-z0-9_-]{1,64}$"
        if not self.operators:
            yield "operators", list(self.operators), "at least one operator identity"
        for name in ("operators", "revoked"):
            for v in getattr(self, name):
                if not re.match(name_re, v):
                    yield name, v, "identities of 1-64 letters, digits, '_' or '-'"
        if self.dashboard_operator and self.dashboard_operator not in self.operators:
            yield "dashboard_operator", self.dashboard_operator, f"one of runtime.operators {list(self.operators)}"
        if bool(self.dashboard_certificate) != bool(self.dashboard_private_key):
            yield "dashboard_certificate", self.dashboard_certificate, "given together with dashboard_private_key"


@dataclass(frozen=True, kw_only=True)
class JournalConfig:
    """What makes a crash resumable (the ``[journal]`` table): every agent and the simulator append their
    inputs to a journal in ``OUT/journal/`` and resume from it; the emulator keeps a checkpoint there.

    Attributes:
        enabled: Journals on (off: a crashed process starts its survey again from the start).
        fsync_interval_s: Longest wall time between two fsyncs of a journal (by a thread of its own): a power
            cut loses at most this much; a killed process loses nothing it committed (every input is
            committed before it acts). 0: fsync at every commit.
        checkpoint_every_s: Mission seconds between two checkpoints of a process's state, from which a
            replay starts instead of the journal's first record; 0: never.
    """

    enabled: bool = True
    fsync_interval_s: float = 1.0
    checkpoint_every_s: float = 600.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not 0.0 <= self.fsync_interval_s <= 600.0:
            yield "fsync_interval_s", self.fsync_interval_s, "an interval in [0, 600] s"
        if not self.checkpoint_every_s >= 0.0:
            yield "checkpoint_every_s", self.checkpoint_every_s, "a duration >= 0 s (0: never)"


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    """One vehicle: its workspace, start and dynamics (local frame, x east, y north, metres).

    ``gps = false`` simulates a vehicle whose GPS never gives a fix (it still surfaces when the planner
    says so); ``driver`` picks where its sensor data come from (``sim`` or ``mavlink`` with the
    ``mavlink`` table).
    """

    workspace: str = "50,-60:250,-60:250,-310:50,-310"
    start_east_m: float = 40.0
    start_north_m: float = -40.0
    start_heading_deg: float = 180.0
    speed_mps: float = 1.0
    max_turn_rate_dps: float = 10.0
    depth_m: float = 5.0
    gps: bool = True
    driver: DriverKind = "sim"
    mavlink: MavlinkDriverConfig = field(default_factory=MavlinkDriverConfig)

    @property
    def polygon(self) -> tuple[tuple[float, float], ...]:
        return parse_polygon(self.workspace)

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        try:
            pts = self.polygon
        except ConfigError as exc:
            yield "workspace", self.workspace, str(exc)
            return
        if len(pts) < 3:
            yield "workspace", self.workspace, "a polygon of at least 3 points"
        elif not _is_convex(pts):
            yield "workspace", self.workspace, "a convex polygon"
        if not 0 < self.speed_mps <= 5:
            yield "speed_mps", self.speed_mps, "a speed in (0, 5] m/s"
        if not self.max_turn_rate_dps > 0:
            yield "max_turn_rate_dps", self.max_turn_rate_dps, "a turn rate > 0"
        if self.depth_m < 0:
            yield "depth_m", self.depth_m, "a depth >= 0"
        for name, value, expected in self.mavlink.problems():
            yield f"mavlink.{name}", value, expected


def _is_convex(pts: tuple[tuple[float, float], ...]) -> bool:
    sign = 0.0
    n = len(pts)
    for i in range(n):
        (x0, y0), (x1, y1), (x2, y2) = pts[i], pts[(i + 1) % n], pts[(i + 2) % n]
        cross = (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1)
        if abs(cross) < 1e-9:
            continue
        if sign == 0.0:
            sign = math.copysign(1.0, cross)
        elif math.copysign(1.0, cross) != sign:
            return False
    return sign != 0.0


@dataclass(frozen=True, kw_only=True)
class Config:
    """A whole mission: every section, and where the file was read from (for relative paths)."""

    mission: MissionConfig = field(default_factory=MissionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    current: CurrentConfig = field(default_factory=CurrentConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    journal: JournalConfig = field(default_factory=JournalConfig)
    vehicles: Mapping[str, VehicleConfig] = field(default_factory=lambda: {"auv1": VehicleConfig()})
    base_dir: str = "."

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.vehicles:
            yield "vehicles", {}, "at least one vehicle"


        for name in self.vehicles:
            if not re.match(r"^[A-Za-z0-9_-]{1,64}$", name):
                yield f"vehicles.{name}", name, "a vehicle name of 1-64 letters, digits, '_' or '-'"
        if len(self.vehicles) > 32:
            yield "vehicles", len(self.vehicles), "at most 32 vehicles"
        from fleet.identities import identity_problems

        for problem in identity_problems(self.vehicles, self.runtime.operators):
            yield "vehicles", list(self.vehicles), f"names distinct from the fleet's other identities: {problem}"
        ratio = self.channel.tdma_slot_s / self.estimator.keyframe_s
        if len(self.vehicles) > 1 and self.channel.comms and abs(ratio - round(ratio)) > 1e-9:
            yield "channel.tdma_slot_s", self.channel.tdma_slot_s, "a whole number of estimator.keyframe_s"
        yield from self._packet_problems()

    def _packet_problems(self) -> Iterator[tuple[str, Any, str]]:
        """The team's largest acoustic packet must fit the configured modem rate's frames."""
        from fleet.modem import MODEM_RATES
        from fleet.wire.packet import MAX_VEHICLES, max_packet_bytes

        n = len(self.vehicles)
        if n < 2 or n > MAX_VEHICLES or not self.channel.comms or not 0 <= self.channel.rate < len(MODEM_RATES):
            return
        need = max_packet_bytes(n, with_fix=any(v.gps for v in self.vehicles.values()))
        rate = MODEM_RATES[self.channel.rate]
        if need > rate.max_bytes:
            fits = [r.rate for r in MODEM_RATES if r.max_bytes >= need]
            yield (
                "channel.rate", self.channel.rate,
                f"a modem rate whose {rate.frames} x {rate.frame_bytes} B frames hold the largest packet of {n} "
                f"vehicles ({need} B): rate {fits[0]} or higher" if fits else f"fewer vehicles ({need} B fit no rate)",
            )

    def resolve(self, relative: str) -> Path:
        """A path from the config, relative to the config file's folder."""
        p = Path(relative)
        return p if p.is_absolute() else Path(self.base_dir) / p

    def replace(self, **sections: Any) -> Config:
        return dataclasses.replace(self, **sections)


# ---------------------------------------------------------------------------------------------- loading


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if tp is type(None):
        return "unset"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        return _build(tp, value, key)
    if origin in (Mapping, dict) or origin is typing.get_origin(Mapping[str, int]):
        _, vt = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        return {str(k): _convert(vt, v, f"{key}.{k}") for k, v in value.items()}
    if origin is tuple:
        (item, *rest) = typing.get_args(tp)
        if rest != [Ellipsis] or not isinstance(value, list):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        return tuple(_convert(item, v, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{key} must be {_describe(tp)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _convert(arg, value, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key} must be {' or '.join(_describe(a) for a in typing.get_args(tp))}, got {value!r}")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ConfigError(f"{key} must be a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp!r}")  # pragma: no cover - programming error


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in names or key == "base_dir":
            known = ", ".join(sorted(n for n in names if n != "base_dir"))
            raise ConfigError(f"{path} is not a known key (known keys here: {known})")
        kwargs[key] = _convert(hints[key], value, path)
    obj = cls(**kwargs)
    for name, value, expected in obj.problems():
        path = f"{prefix}.{name}" if prefix else name
        raise ConfigError(f"{path} must be {expected}, got {value!r}")
    return obj


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value``; the value is read as TOML, or else kept as a string."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def _apply_override(data: dict[str, Any], path: list[str], value: Any) -> None:
    node = data
    for part in path[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(path)}: {part} is not a table")
        node = child
    node[path[-1]] = value


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Load and validate a config file (or the defaults when ``path`` is None)."""
    data: dict[str, Any] = {}
    base = Path(".")
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError as exc:
            raise ConfigError(f"config file {str(p)!r} does not exist") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from exc
        base = p.parent
    for item in overrides or []:
        keys, value = parse_override(item)
        _apply_override(data, keys, value)
    cfg: Config = _build(Config, data, "")
    if path is not None and "vehicles" not in data:
        raise ConfigError(f"config file {str(path)!r} has no [vehicles] table: name at least one vehicle, "
                          "for example [vehicles.auv1] with its workspace")
    return dataclasses.replace(cfg, base_dir=str(base))
