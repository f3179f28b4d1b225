"""A synthetic fleet over real Zenoh, for the dashboard's tests, benchmark and demo: no agent processes.

:class:`SyntheticFleet` starts the channel emulator's :class:`~channel_emulator.runtime.router.ChannelRouter` on a
loopback endpoint and, in one thread, steps a real :class:`~simulation.runner.VehicleRun` per vehicle (the
simulator driving the vehicle's own :class:`~vehicle_agent.agent_core.VehicleCore`) in mission time at the
config's time scale. Each vehicle has its own Zenoh peer (as an agent would) that publishes its map,
pose graph, plan and status (built by :mod:`vehicle_agent.runtime.telemetry`, as the agent's are) at
``[runtime]`` rates and serves them as latest state; a simulator peer publishes the truth; at the start
of each vehicle's TDMA slot its peer sends the core's cooperative packet through the emulator, which
decides each copy's fate, publishes the packet events and delivers the copies that arrive to the
receiver's core (so the pose graphs hold teammates' poses, odometry and ranges).

Concurrency: the stepping thread owns the runs and does all the publishing; the peers' arrival
callbacks only push onto the bounded ``_arrivals`` queue, drained by the stepping thread; :meth:`close`
stops it.
When the CPU cannot keep up with the time scale, mission time runs slower than the clock and the
transmissions' send times are those of the clock (the emulator stamps them).

With ``runtime.security = "mtls"`` (the default) every session is mutual TLS with its own identity, from
throwaway credentials made at start in :attr:`SyntheticFleet.credentials` (removed at close), which a
dashboard joining the fleet is given too.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.router import ChannelRouter, RouterSettings
from fleet.certificate_authority import issue_fleet_credentials
from fleet.clock import ScaledClock
from fleet.config import Config
from fleet.credentials import Credentials, load_credentials
from fleet.identities import EMULATOR, SIMULATOR, fleet_identities
from fleet.keys import FleetKeys
from fleet.seeds import channel_rng, vehicle_rngs
from fleet.transport.port import LatestState
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import AcousticRx, AcousticTx, Truth
from simulation.runner import VehicleRun
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.runtime import telemetry

__all__ = ["SyntheticFleet", "credentials_of", "free_endpoint"]

_log = logging.getLogger(__name__)


_RUNNING: dict[str, Path] = {}  # endpoint -> credentials folder of each running secure fleet (tests' lookup)


def credentials_of(endpoint: str) -> Path | None:
    """The credentials folder of the running :class:`SyntheticFleet` on ``endpoint`` (None: none, or no TLS)."""
    return _RUNNING.get(endpoint)


def free_endpoint(host: str = "127.0.0.1", scheme: str = "tcp") -> str:
    """A Zenoh endpoint (``tcp/`` or ``tls/``) on a free loopback port."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"{scheme}/{host}:{s.getsockname()[1]}"


class SyntheticFleet:
    """Vehicles, simulator and channel emulator on loopback Zenoh (see the module docstring).

    Args:
        cfg: The mission (vehicles, channel, ``[runtime]`` time scale and rates).
        endpoint: Where the emulator's router listens (default: a free loopback port).
        time_scale: Overrides ``[runtime].time_scale``.
        seed: Seeds the vehicles and the channel.
        serve_state: Serve every topic as latest state (what a restarted dashboard queries).
    """

    def __init__(
        self,
        cfg: Config,
        *,
        endpoint: str | None = None,
        time_scale: float | None = None,
        seed: int = 1,
        serve_state: bool = True,
    ) -> None:
        self.cfg = cfg
        self.secure = cfg.runtime.security == "mtls"
        self.endpoint = endpoint or free_endpoint(scheme="tls" if self.secure else "tcp")
        self.credentials: Path | None = None
        self.time_scale = cfg.runtime.time_scale if time_scale is None else time_scale
        self.keys = FleetKeys(cfg.runtime.fleet_id)
        self.vehicles = tuple(cfg.vehicles)
        self.serve_state = serve_state
        model = SingleReadingModel.from_config(cfg)
        seeded = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, seed=seed))
        rngs = vehicle_rngs(seeded)
        self.runs = [VehicleRun(name, cfg, v, model, rngs[name]) for name, v in cfg.vehicles.items()]
        self.params = channel_params(cfg)
        self._channel_rng = channel_rng(seeded)
        self.by_name = {r.name: r for r in self.runs}
        # A packet names its slot, so the emulator must keep its declared send time (the slot's start):
        # it does for transmissions at most this late, mission s; later ones are not sent (a missed slot).
        self._max_send_lag_s = 4.0 * cfg.channel.tdma_slot_s
        self.missed_slots = 0
        self._arrivals: queue.Queue[bytes] = queue.Queue(maxsize=4096)
        self._decoder = MessageDecoder("synthetic fleet", strict=False)
        self.arrivals_used = 0
        self.clock: ScaledClock | None = None
        self.router: ChannelRouter | None = None
        self._agents: dict[str, ZenohTransport] = {}
        self._states: dict[str, LatestState] = {}
        self._tokens: list[Any] = []
        self._sim: ZenohTransport | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failure: BaseException | None = None
        self.published: dict[str, int] = {"map": 0, "graph": 0, "plan": 0, "status": 0, "truth": 0, "tx": 0}
        self.publish_log: list[tuple[str, float, float]] = []  # (vehicle, map t_s, wall s) when recording
        self.record_publish_times = False
        self.mission_t_s = 0.0

    # ------------------------------------------------------------------------------------ lifecycle

    def _identity(self, name: str) -> Credentials | None:
        if not self.secure:
            return None
        if self.credentials is None:
            self.credentials = Path(tempfile.mkdtemp(prefix="fleet-credentials-"))
            names = [i.name for i in fleet_identities(self.vehicles, self.cfg.runtime.operators)]
            issue_fleet_credentials(self.credentials, names)
        return load_credentials(self.credentials, name)

    def start(self) -> SyntheticFleet:
        from fleet.transport.zenoh_config import RouterSecurity, agent_config, shore_config

        try:
            creds = self._identity(EMULATOR)
            security = None if creds is None else RouterSecurity(credentials=creds, operators=self.cfg.runtime.operators)
            self.clock = ScaledClock(self.time_scale)
            self.router = ChannelRouter(
                model=ChannelModel(self.params, self._channel_rng), vehicles=self.vehicles, clock=self.clock,
                keys=self.keys, listen=self.endpoint,
                settings=RouterSettings(
                    shared_memory=False, strict=False, max_send_lag_s=self._max_send_lag_s,
                    initial_positions={r.name: (r.vehicle.start_east_m, r.vehicle.start_north_m, r.vehicle.depth_m)
                                       for r in self.runs},
                    security=security,
                ),
            ).start()
            for name in self.vehicles:
                t = ZenohTransport(agent_config(vehicle=name, router=self.endpoint, shared_memory=False,
                                                credentials=self._identity(name)), name=name).start()
                self._agents[name] = t
                self._tokens.append(t.subscribe(self.keys.acoustic_rx(name), self._on_rx))
                if self.serve_state:
                    self._states[name] = LatestState(t, self.keys.state(name, "map").rsplit("/", 1)[0] + "/*")
                self._tokens.append(t.declare_liveliness(self.keys.alive("agent", name)))
            self._sim = ZenohTransport(shore_config(router=self.endpoint, name="sim", shared_memory=False,
                                                    credentials=self._identity(SIMULATOR)), name="sim").start()
            self._tokens.append(self._sim.declare_liveliness(self.keys.alive("sim", "sim")))
            self._thread = threading.Thread(target=self._run, name="synthetic-fleet", daemon=True)
            self._thread.start()
            if self.credentials is not None:
                _RUNNING[self.endpoint] = self.credentials
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        for tok in self._tokens:
            tok.close()
        for st in self._states.values():
            st.close()
        for t in self._agents.values():
            t.close()
        if self._sim is not None:
            self._sim.close()
        if self.router is not None:
            self.router.close()
        if self.credentials is not None:
            _RUNNING.pop(self.endpoint, None)
            shutil.rmtree(self.credentials, ignore_errors=True)

    def __enter__(self) -> SyntheticFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop_vehicles(self) -> None:
        """Stop stepping and publishing (the router keeps running)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)

    def publish_latest(self) -> None:
        """After :meth:`stop_vehicles`: publish (and serve) every topic of every vehicle as its core is now."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("publish_latest needs the vehicles stopped (stop_vehicles)")
        for r in self.runs:
            self._telemetry(r, {"map", "graph", "plan", "status"})

    # ------------------------------------------------------------------------------------ stepping

    def _on_rx(self, key: str, payload: bytes) -> None:
        try:
            self._arrivals.put_nowait(payload)
        except queue.Full:  # counted by the cores' packets never arriving; the fleet carries on
            pass

    def _deliver(self) -> None:
        """Hand every arrival that came to its receiver's core (the emulator's TxReports are not needed)."""
        while True:
            try:
                payload = self._arrivals.get_nowait()
            except queue.Empty:
                return
            msg = self._decoder.decode(payload)
            if isinstance(msg, AcousticRx) and msg.receiver in self.by_name and msg.sender in self.by_name:
                run = self.by_name[msg.receiver]
                if not run.done:
                    run.core.on_arrival(msg)
                    self.arrivals_used += 1

    def _publish(self, name: str, topic: str, payload: bytes) -> None:
        t = self._agents[name]
        t.publish(self.keys.telemetry(name, topic), payload, reliable=False)  # type: ignore[arg-type]
        if self.serve_state:
            self._states[name].update(self.keys.state(name, topic), payload)  # type: ignore[arg-type]
        self.published[topic] += 1

    def _telemetry(self, run: VehicleRun, topics: set[str]) -> None:
        core = run.core
        if "map" in topics:
            self._publish(run.name, "map", encode(telemetry.map_image(core)))
            if self.record_publish_times:
                self.publish_log.append((run.name, core.t_s, time.time()))
        if "status" in topics:
            self._publish(run.name, "status", encode(telemetry.status(core)))
        if "plan" in topics:
            self._publish(run.name, "plan", encode(telemetry.plan(core)))
        if "graph" in topics:
            self._publish(run.name, "graph", encode(telemetry.pose_graph(core, max_poses=60)))

    def _run(self) -> None:
        assert self.clock is not None and self._sim is not None
        rt = self.cfg.runtime
        periods = {"map": 1.0 / rt.map_rate_hz, "graph": 1.0 / rt.graph_rate_hz, "plan": 1.0 / rt.graph_rate_hz,
                   "status": 1.0 / rt.status_rate_hz}
        next_wall = dict.fromkeys(periods, 0.0)
        keyframe_s = self.cfg.estimator.keyframe_s
        slot_s = self.params.tdma_slot_s
        seq = 0
        try:
            t = 0.0
            while not self._stop.is_set():
                t += keyframe_s
                if not self.clock.sleep_until(t, self._stop):
                    break
                for r in self.runs:
                    r.step()
                    tr = r.sim.truth
                    self._sim.publish(
                        self.keys.truth(r.name),
                        encode(Truth(vehicle=r.name, t_s=t, east_m=tr.east_m, north_m=tr.north_m, depth_m=tr.depth_m,
                                     heading_rad=tr.yaw_rad)),
                        reliable=False,
                    )
                    self.published["truth"] += 1
                self.mission_t_s = t
                self._deliver()
                for r in self.runs:  # TDMA: the slot's owner transmits its packet at the slot's start
                    slot = None if r.done else r.core.slot_due(r.t_s)
                    if slot is not None and self.clock.now_s() - slot * slot_s > 0.5 * self._max_send_lag_s:
                        self.missed_slots += 1  # fallen behind the clock
                        continue
                    payload = None if slot is None else r.core.make_packet(slot)
                    if slot is None or payload is None:
                        continue
                    seq += 1
                    msg = AcousticTx(payload=payload, send_time_s=slot * slot_s, seq=seq)
                    self._agents[r.name].publish(self.keys.acoustic_tx(r.name), encode(msg), reliable=True)
                    self.published["tx"] += 1
                wall = time.time()
                due = {k for k, nw in next_wall.items() if wall >= nw}
                for k in due:
                    next_wall[k] = wall + periods[k]
                if due:
                    for r in self.runs:
                        self._telemetry(r, due)
                if all(r.done for r in self.runs) and not math.isinf(t):
                    for r in self.runs:
                        self._telemetry(r, {"status", "map"})
                    break
        except BaseException as exc:
            _log.exception("synthetic fleet failed")
            self.failure = exc
