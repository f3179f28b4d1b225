"""A synthetic fleet over real Zenoh, for the dashboard's tests, benchmark and demo: no agent processes.

:class:`SyntheticFleet` starts the channel emulator's :class:`~channel_emulator.router.ChannelRouter` on a
loopback endpoint and, in one thread, steps a real :class:`~fleet.runner.VehicleRun` per vehicle (the
simulator driving the vehicle's own :class:`~vehicle_agent.agent_core.VehicleCore`) in mission time at the
config's time scale. Each vehicle has its own Zenoh peer (as an agent would) that publishes its map,
pose graph, plan and status at ``[runtime]`` rates and serves them as latest state; a simulator peer
publishes the truth; at the start of each vehicle's TDMA slot its peer sends an acoustic transmission
through the emulator, which decides each copy's fate and publishes the packet events.

Concurrency: the stepping thread owns the runs and does all the publishing; :meth:`close` stops it.
When the CPU cannot keep up with the time scale, mission time runs slower than the clock and the
transmissions' send times are those of the clock (the emulator stamps them).
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from typing import Any

import numpy as np

from channel_emulator.channel_model import ChannelModel, ChannelParams
from channel_emulator.loss_models import loss_from
from channel_emulator.router import ChannelRouter
from fleet.clock import ScaledClock
from fleet.config import Config
from fleet.keys import FleetKeys
from fleet.runner import VehicleRun, build_sensor_curve
from fleet.telemetry_codec import AcousticTx, MapImage, Plan, PoseGraph, Status, Truth, encode
from fleet.transport import LatestState, ZenohTransport
from vehicle_agent.reading_model import ConfidenceLevels, SingleReadingModel

__all__ = ["SyntheticFleet", "free_endpoint", "map_image", "pose_graph"]

_log = logging.getLogger(__name__)


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A Zenoh TCP endpoint on a free loopback port."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def map_image(run: VehicleRun, t_s: float) -> MapImage:
    """The vehicle's coverage map as the dashboard receives it (P(W ≥ w_th), row 0 south)."""
    cmap = run.estimator.coverage
    m = cmap.metrics()
    e0, _, n0, _ = run.workspace.bounds_m
    img = np.asarray(np.round(np.asarray(cmap.prob_covered_grid).T * 255.0), dtype=np.uint8)
    return MapImage(
        vehicle=run.name, t_s=t_s, origin_east_m=e0, origin_north_m=n0, cell_m=run.workspace.cell_m,
        image=np.ascontiguousarray(img), covered_fraction=m.fraction_covered, mean_confidence=m.mean_confidence,
    )


def pose_graph(run: VehicleRun, t_s: float, max_poses: int = 60) -> PoseGraph:
    """The vehicle's sliding window (at most ``max_poses`` of its poses, evenly spaced, newest included)."""
    sm = run.estimator.smoother
    ks = np.unique(np.linspace(sm.window_start, sm.num_keyframes - 1, min(max_poses, sm.window_size)).astype(int))
    beliefs = [sm.belief(int(k)) for k in ks]
    return PoseGraph(
        vehicle=run.name,
        t_s=t_s,
        times_s=np.array([b.t_s for b in beliefs], dtype=np.float64),
        poses=np.array([[b.east_m, b.north_m, b.yaw_rad] for b in beliefs], dtype=np.float64).reshape(-1, 3),
        cov_xy_m2=np.array([b.cov_en_m2 for b in beliefs], dtype=np.float32).reshape(-1, 2, 2),
        t_sw_s=beliefs[0].t_s if beliefs else 0.0,
    )


class SyntheticFleet:
    """Vehicles, simulator and channel emulator on loopback Zenoh (see the module docstring).

    Args:
        cfg: The mission (vehicles, channel, ``[runtime]`` time scale and rates).
        endpoint: Where the emulator's router listens (default: a free loopback port).
        time_scale: Overrides ``[runtime].time_scale``.
        payload_bytes: Size of each acoustic transmission.
        seed: Seeds the vehicles and the channel.
        serve_state: Serve every topic as latest state (what a restarted dashboard queries).
    """

    def __init__(
        self,
        cfg: Config,
        *,
        endpoint: str | None = None,
        time_scale: float | None = None,
        payload_bytes: int = 120,
        seed: int = 1,
        serve_state: bool = True,
    ) -> None:
        self.cfg = cfg
        self.endpoint = endpoint or free_endpoint()
        self.time_scale = cfg.runtime.time_scale if time_scale is None else time_scale
        self.keys = FleetKeys(cfg.runtime.fleet_id)
        self.vehicles = tuple(cfg.vehicles)
        self.payload_bytes = payload_bytes
        self.serve_state = serve_state
        curve = build_sensor_curve(cfg)
        model = SingleReadingModel(curve, ConfidenceLevels(cfg.coverage.levels, cfg.coverage.w_th))
        ss = np.random.SeedSequence(seed)
        children = ss.spawn(len(self.vehicles) + 1)
        self.runs = [
            VehicleRun(name, cfg, v, model, np.random.default_rng(child))
            for (name, v), child in zip(cfg.vehicles.items(), children[:-1], strict=True)
        ]
        ch = cfg.channel
        self.params = ChannelParams(
            sound_speed_mps=ch.sound_speed_mps, range_sigma_m=ch.range_sigma_m, default_rate=ch.rate,
            overhead_s=ch.overhead_s, tdma_slot_s=ch.tdma_slot_s, tdma_order=self.vehicles, guard_s=ch.guard_s,
            max_range_m=ch.max_range_m,
            loss=loss_from(ch.loss_model, ch.loss_probability, burst_packets=ch.burst_packets),
        )
        self._channel_rng = np.random.default_rng(children[-1])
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

    def start(self) -> SyntheticFleet:
        from fleet.zenoh_config import agent_config, shore_config

        try:
            self.clock = ScaledClock(self.time_scale)
            self.router = ChannelRouter(
                model=ChannelModel(self.params, self._channel_rng), vehicles=self.vehicles, clock=self.clock,
                keys=self.keys, listen=self.endpoint, shared_memory=False,
                initial_positions={r.name: (r.vehicle.start_east_m, r.vehicle.start_north_m, r.vehicle.depth_m) for r in self.runs},
                strict=False,
            ).start()
            for name in self.vehicles:
                t = ZenohTransport(agent_config(vehicle=name, router=self.endpoint, shared_memory=False), name=name).start()
                self._agents[name] = t
                if self.serve_state:
                    self._states[name] = LatestState(t, self.keys.state(name, "map").rsplit("/", 1)[0] + "/*")
                self._tokens.append(t.declare_liveliness(self.keys.alive("agent", name)))
            self._sim = ZenohTransport(shore_config(router=self.endpoint, name="sim", shared_memory=False), name="sim").start()
            self._tokens.append(self._sim.declare_liveliness(self.keys.alive("sim", "sim")))
            self._thread = threading.Thread(target=self._run, name="synthetic-fleet", daemon=True)
            self._thread.start()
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

    def __enter__(self) -> SyntheticFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop_vehicles(self) -> None:
        """Stop stepping and publishing (the router keeps running)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)

    # ------------------------------------------------------------------------------------ stepping

    def _publish(self, name: str, topic: str, payload: bytes) -> None:
        t = self._agents[name]
        t.publish(self.keys.telemetry(name, topic), payload, reliable=False)  # type: ignore[arg-type]
        if self.serve_state:
            self._states[name].update(self.keys.state(name, topic), payload)  # type: ignore[arg-type]
        self.published[topic] += 1

    def _telemetry(self, run: VehicleRun, t_s: float, topics: set[str]) -> None:
        core = run.core
        if "map" in topics:
            self._publish(run.name, "map", encode(map_image(run, t_s)))
            if self.record_publish_times:
                self.publish_log.append((run.name, t_s, time.time()))
        if "status" in topics:
            b = core.belief()
            m = core.coverage.metrics()
            out = core.last_output
            mode = "done" if core.done else (str(out.phase) if out is not None else "start")
            st = Status(
                vehicle=run.name, t_s=t_s, mode=mode, east_m=b.east_m, north_m=b.north_m, heading_rad=b.yaw_rad,
                cov_xy_m2=np.asarray(b.cov_en_m2, dtype=np.float64), path_length_m=core.est_path_m,
                covered_fraction=m.fraction_covered, acomms_sent=self.published["tx"], done=core.done,
            )
            self._publish(run.name, "status", encode(st))
        if "plan" in topics:
            first = max(core.last_output.leg_index, 0) if core.last_output is not None else 0
            legs = core.planner.planned_tracks()[first : first + 4]
            pts = [
                p
                for leg in legs
                for p in (leg.waypoints_en_m or ((leg.start_east_m, leg.start_north_m), (leg.end_east_m, leg.end_north_m)))
            ]
            plan = Plan(
                vehicle=run.name, t_s=t_s, planner=self.cfg.mission.planner,
                waypoints=np.array(pts, dtype=np.float64).reshape(-1, 2), spacing_m=float(core.planner.spacing_m or 0.0),
            )
            self._publish(run.name, "plan", encode(plan))
        if "graph" in topics:
            self._publish(run.name, "graph", encode(pose_graph(run, t_s)))

    def _run(self) -> None:
        assert self.clock is not None and self._sim is not None
        rt = self.cfg.runtime
        periods = {"map": 1.0 / rt.map_rate_hz, "graph": 1.0 / rt.graph_rate_hz, "plan": 1.0 / rt.graph_rate_hz,
                   "status": 1.0 / rt.status_rate_hz}
        next_wall = dict.fromkeys(periods, 0.0)
        keyframe_s = self.cfg.estimator.keyframe_s
        slot_s = self.params.tdma_slot_s
        next_slot = 0
        rng = np.random.default_rng(7)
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
                while next_slot * slot_s <= t:  # TDMA: the slot's owner transmits at its start
                    owner = self.vehicles[next_slot % len(self.vehicles)]
                    send_t = next_slot * slot_s
                    next_slot += 1
                    if send_t < t - 5.0:  # fallen behind the clock: skip stale slots
                        continue
                    payload = rng.integers(0, 256, self.payload_bytes, dtype=np.uint8).tobytes()
                    msg = AcousticTx(payload=payload, send_time_s=min(send_t, self.clock.now_s()), seq=next_slot)
                    self._agents[owner].publish(self.keys.acoustic_tx(owner), encode(msg), reliable=True)
                    self.published["tx"] += 1
                wall = time.time()
                due = {k for k, nw in next_wall.items() if wall >= nw}
                for k in due:
                    next_wall[k] = wall + periods[k]
                if due:
                    for r in self.runs:
                        self._telemetry(r, t, due)
                if all(r.done for r in self.runs) and not math.isinf(t):
                    for r in self.runs:
                        self._telemetry(r, t, {"status", "map"})
                    break
        except BaseException as exc:
            _log.exception("synthetic fleet failed")
            self.failure = exc
