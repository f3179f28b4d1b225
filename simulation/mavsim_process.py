"""A MAVLink vehicle simulator: the project's :class:`~simulation.vehicle.VehicleSimulator` behind an
ArduSub-like autopilot, for an agent or a ground station, as ArduPilot's SITL would be.

``fleet mavsim --config X --vehicle NAME [--listen tcp:127.0.0.1:5760] [--send-to udpout:HOST:PORT]``

* **Links.** Listens on TCP (``--listen tcp:HOST:PORT``, the default, accepts any number of clients;
  ``--listen none`` for none) and/or sends to UDP endpoints (``--send-to udpout:HOST:PORT``, replies are read
  from the same socket). Every message goes to every link.
* **Time.** The simulation advances in steps of ``step_s`` simulated seconds at ``time_scale`` times real
  time. The autopilot's boot clock (``time_boot_ms``, ``time_usec``) counts simulated seconds from the
  process start: a restarted mavsim is a rebooted autopilot. With ``--epoch UNIX_S`` (``fleet up`` gives
  the fleet's) the simulated time is the fleet's mission time, ``time_scale`` x (wall time - epoch): the
  vehicle waits at its start, thrusters off and sending only heartbeats, until mission time 0 (or starts
  at the mission time it was started at), and its truth's ``t_s`` is mission time.
* **Telemetry** (all from the simulator's truth and sensor models): HEARTBEAT (MAV_TYPE_SUBMARINE or
  SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, the custom mode, armed) each ``heartbeat_period_s``
  simulated seconds and at least once a wall second, as an autopilot's 1 Hz;
  every step ATTITUDE (the compass), VISION_POSITION_DELTA (the DVL), GLOBAL_POSITION_INT and
  LOCAL_POSITION_NED (the truth, as a perfect EKF), SCALED_PRESSURE2 (depth); GPS_RAW_INT with a 3D fix
  when the simulator gives a fix (only at the surface, every ``planner.gps_fix_interval_s``), with no fix
  once a second otherwise; SYSTEM_TIME; POSITION_TARGET_* once a second while a target is set.
  The DVL's white noise per step is scaled by sqrt(keyframe_s / step_s), so that the keyframe average the
  agent computes has exactly the configured ``noise.dvl_sigma_mps`` (the estimator's model).
* **Commands.** SET_MODE and COMMAND_LONG DO_SET_MODE (ArduSub or ArduRover mode numbers),
  COMPONENT_ARM_DISARM, DO_CHANGE_SPEED; SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED in GUIDED (a position:
  head for it at the cruise speed and stop within the arrival radius; a velocity: hold it for 3 s);
  the mission protocol both ways (MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK,
  MISSION_REQUEST_LIST, MISSION_CLEAR_ALL) and AUTO mode flying the NAV_WAYPOINTs, with MISSION_CURRENT
  and MISSION_ITEM_REACHED. Disarmed, the vehicle stops its thrusters and floats up (it is buoyant).
  Depth follows the simulator: a target shallower than 0.2 m surfaces, any other dives to
  ``vehicle.depth_m``.
* **Truth.** With ``--router tls/HOST:PORT`` (as the simulator's identity, ``sim``) the truth is published for the channel emulator and the
  dashboard, as the plain simulator does: a :class:`~fleet.wire.messages.Truth` on
  ``FleetKeys(runtime.fleet_id).truth(NAME)`` after every step (newest wins), from a Zenoh client
  (:func:`fleet.transport.zenoh_config.tool_config`) that keeps retrying while the router is away. Its ``t_s`` is
  the simulator's time (mission time with ``--epoch``), which a restart continues. With ``--truth-log PATH`` every step's truth is also
  appended to a CSV file (``t_s,boot_s,east_m,north_m,depth_m,yaw_rad``; ``boot_s`` is the autopilot's
  boot clock, which a restart resets).
* **Restarts.** With ``--state-file``, the truth and the mission are saved every simulated second; a
  restarted mavsim resumes from them after drifting, thrusters off, for the time it was down, so
  killing and restarting it is an autopilot reboot on a vehicle that kept existing.

The autopilot itself (modes, guidance, mission, telemetry) is :class:`simulation.autopilot.SimulatedAutopilot`;
this module adds the links, the time scale, persistence and the command line.

Concurrency: one thread runs the whole simulator (:meth:`MavsimServer.run`); :meth:`MavsimServer.start`
runs it on a thread of its own for in-process use. :class:`TruthPublisher` owns the Zenoh session on a
thread of its own; the simulator thread only replaces its one-slot mailbox.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fleet import process_kit
from fleet.config import Config, load_config
from fleet.credentials import Credentials
from fleet.errors import ConfigError, FleetError
from fleet.geodetic import DEFAULT_SIM_ORIGIN_DEG
from fleet.identities import SIMULATOR
from fleet.mavlink.codec import MavlinkCodec
from fleet.mavlink.endpoint import Endpoint, parse_endpoint
from fleet.mavlink.links import ByteLink, open_link
from fleet.rejections import RejectionCounter
from fleet.wire.messages import Truth
from simulation.autopilot import MavsimConfig, SimulatedAutopilot, mission_from_state
from simulation.vehicle import TruthState

__all__ = ["MavsimConfig", "MavsimServer", "SimulatedAutopilot", "TruthLog", "TruthPublisher", "main", "resume_state",
           "start_on_mission_clock"]

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- truth


class TruthPublisher:
    """Publishes one vehicle's truth over Zenoh from a thread of its own, newest wins.

    The session is a client of the fleet's router (:func:`fleet.transport.zenoh_config.tool_config`); while the
    router cannot be reached, opening is retried every ``retry_s`` and truths are dropped (counted).
    ``_lock`` guards the one-slot mailbox ``_latest`` and the counters.

    Args:
        router: the router's Zenoh endpoint (``tls/HOST:PORT``).
        fleet_id: the fleet's key namespace (``runtime.fleet_id``).
        vehicle: the vehicle's name.
        retry_s: wall seconds between attempts to reach the router.
        credentials: the simulator's identity (``sim``: the truth is the simulator's to publish), for ``tls/``.
    """

    def __init__(
        self, router: str, fleet_id: str, vehicle: str, *, retry_s: float = 1.0, credentials: Credentials | None = None
    ) -> None:
        from fleet.keys import FleetKeys
        from fleet.transport import zenoh_config

        self.key = FleetKeys(fleet_id).truth(vehicle)
        self.vehicle = vehicle
        self._zenoh_cfg = zenoh_config.tool_settings(router=router, timeout_ms=1000, shared_memory=False,
                                                     credentials=credentials)
        self._retry_s = retry_s
        self._lock = threading.Lock()
        self._latest: Truth | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0
        self.dropped = 0
        self.connect_failures = 0

    def offer(self, truth: TruthState) -> None:
        """Queue ``truth`` for publication, replacing any not yet published."""
        msg = Truth(vehicle=self.vehicle, t_s=truth.t_s, east_m=truth.east_m, north_m=truth.north_m,
                    depth_m=truth.depth_m, heading_rad=truth.yaw_rad)
        with self._lock:
            if self._latest is not None:
                self.dropped += 1
            self._latest = msg
        self._wake.set()

    def start(self) -> TruthPublisher:
        self._thread = threading.Thread(target=self._run, name=f"truth-{self.vehicle}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    def _run(self) -> None:
        from fleet.transport import zenoh_config
        from fleet.transport.port import TransportError
        from fleet.transport.zenoh_transport import ZenohTransport
        from fleet.wire.codec import encode

        while not self._stop.is_set():
            transport = ZenohTransport(zenoh_config.build(self._zenoh_cfg), name=f"mavsim-{self.vehicle}")
            try:
                transport.start()
            except TransportError as exc:
                with self._lock:
                    self.connect_failures += 1
                    first = self.connect_failures == 1
                if first:
                    _log.warning("truth not published yet (router unreachable, retrying): %s", exc)
                self._stop.wait(self._retry_s)
                continue
            try:
                while not self._stop.is_set():
                    self._wake.wait(0.5)
                    self._wake.clear()
                    with self._lock:
                        msg, self._latest = self._latest, None
                    if msg is not None:
                        transport.publish(self.key, encode(msg), reliable=False)
                        with self._lock:
                            self.published += 1
            except TransportError as exc:
                _log.warning("publishing truth failed, reconnecting: %s", exc)
            finally:
                transport.close()


class TruthLog:
    """Appends every step's truth to a CSV file (``t_s,boot_s,east_m,north_m,depth_m,yaw_rad``)."""

    HEADER = "t_s,boot_s,east_m,north_m,depth_m,yaw_rad\n"

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)  # the run folder may not be made yet by its other pieces
        new = not path.exists() or path.stat().st_size == 0
        self._f = path.open("a", encoding="utf-8", buffering=1)  # line-buffered: a kill loses no step
        if new:
            self._f.write(self.HEADER)

    def write(self, truth: TruthState, boot_s: float) -> None:
        self._f.write(f"{truth.t_s:.3f},{boot_s:.3f},{truth.east_m:.4f},{truth.north_m:.4f},"
                      f"{truth.depth_m:.4f},{truth.yaw_rad:.6f}\n")

    def close(self) -> None:
        self._f.close()


# ---------------------------------------------------------------------------------------------- server


class MavsimServer:
    """Runs a :class:`SimulatedAutopilot` at ``time_scale`` times real time against its links.

    One thread does everything: it waits on the links until the next step is due, answers what arrives,
    steps the simulation and sends the telemetry to every link.

    Args:
        autopilot: the simulated vehicle.
        links: transports to serve (TCP server, UDP out, ...); closed by :meth:`close`.
        time_scale: simulated seconds per wall second (> 0).
        state_file: where to save the truth and mission every simulated second, or None.
        on_truth: called with the truth after every step (to publish it), or None.
        rejections: where broken input frames are counted.
        epoch_wall_s: the Unix time of simulated time 0 (the fleet's mission epoch); None: the simulation
            starts now from wherever its truth is.
    """

    def __init__(self, autopilot: SimulatedAutopilot, links: Sequence[ByteLink], *, time_scale: float = 1.0,
                 state_file: Path | None = None, on_truth: Callable[[TruthState], None] | None = None,
                 rejections: RejectionCounter | None = None, epoch_wall_s: float | None = None) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.epoch_wall_s = epoch_wall_s
        self.autopilot = autopilot
        self.links = list(links)
        self.time_scale = time_scale
        self.state_file = state_file
        self.on_truth = on_truth
        self.rejections = rejections if rejections is not None else RejectionCounter("mavsim")
        self._codec = MavlinkCodec(autopilot.sim_cfg.system_id, autopilot.sim_cfg.component_id)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0
        self.sent = 0
        self._last_heartbeat_wall = -math.inf

    def _broadcast(self, msgs: Sequence[Any]) -> None:
        if not msgs:
            return
        data = b"".join(self._codec.encode(m) for m in msgs)
        self.sent += len(msgs)
        if any(m.get_type() == "HEARTBEAT" for m in msgs):
            self._last_heartbeat_wall = time.monotonic()
        for link in self.links:
            link.send(data)

    def _receive(self, timeout_s: float) -> None:
        per_link = timeout_s / max(1, len(self.links))
        for link in self.links:
            for chunk in link.recv(per_link):
                for msg in self._codec.parse(chunk):
                    mtype = msg.get_type()
                    if mtype == "BAD_DATA":
                        self.rejections.reject("bad_frame", str(getattr(msg, "reason", "")))
                    elif not mtype.startswith("UNKNOWN_"):
                        self._broadcast(self.autopilot.handle(msg, time.monotonic()))

    def run(self, *, duration_s: float | None = None) -> None:
        """Serve until :meth:`stop` (or ``duration_s`` simulated seconds)."""
        ap = self.autopilot
        dt = ap.sim_cfg.step_s
        t_start = ap.sim.truth.t_s
        # Simulated time t is due at wall time base + t / time_scale.
        base = self.epoch_wall_s if self.epoch_wall_s is not None else time.time() - t_start / self.time_scale
        elapsed = 0.0
        next_save = 0.0
        while not self._stop.is_set() and (duration_s is None or elapsed < duration_s - 1e-9):
            due = base + (t_start + elapsed + dt) / self.time_scale
            while not self._stop.is_set():
                left = due - time.time()
                if left <= 0:
                    break
                if time.monotonic() - self._last_heartbeat_wall >= 1.0:  # 1 Hz of wall time at the least
                    self._broadcast([ap.heartbeat()])
                self._receive(min(left, 0.02))
            self._broadcast(ap.step(time.monotonic()))
            elapsed += dt
            self.steps += 1
            if self.on_truth is not None:
                self.on_truth(ap.sim.truth)
            if self.state_file is not None and elapsed >= next_save:
                next_save = elapsed + 1.0
                _save_state(self.state_file, ap.state(time.time()))

    def stop(self) -> None:
        self._stop.set()

    def start(self) -> MavsimServer:
        """Run on a thread of its own."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name=f"mavsim-{self.autopilot.name}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for link in self.links:
            link.close()

    def __enter__(self) -> MavsimServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _save_state(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state))
    tmp.replace(path)  # atomic: a kill never leaves half a file


def resume_state(path: Path, *, time_scale: float) -> tuple[TruthState, list[list[Any]], float] | None:
    """(truth, mission rows, simulated seconds it was down) from a state file, or None without one."""
    try:
        data = json.loads(path.read_text())
        truth = TruthState(**data["truth"])
        down_s = max(0.0, (time.time() - float(data["saved_unix_s"])) * time_scale)
        return truth, list(data["mission"]), down_s
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"state file {str(path)!r} cannot be used: {exc}") from exc


# ---------------------------------------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet mavsim", description="a MAVLink vehicle simulator (ArduSub-like)")
    p.add_argument("--config", help="mission config (TOML); the defaults when omitted")
    p.add_argument("--vehicle", help="vehicle name in the config (the first one by default)")
    p.add_argument("--listen", default="tcp:127.0.0.1:5760",
                   help="TCP endpoint to listen on, tcp:HOST:PORT (port 0: any free port), or 'none'")
    p.add_argument("--send-to", action="append", default=[], metavar="udpout:HOST:PORT",
                   help="a MAVLink UDP endpoint to send to (repeatable)")
    p.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--origin", help="geodetic origin LAT,LON of the local frame (deg)")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--vehicle-type", choices=("sub", "rover"), default="sub")
    p.add_argument("--seed", type=int, help="random seed (the config's mission.seed by default)")
    p.add_argument("--state-file", help="save truth and mission here; resume from it on restart")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    p.add_argument("--router", help="publish the truth over Zenoh to the fleet's router, tls/HOST:PORT")
    process_kit.add_credentials_arg(p)
    p.add_argument("--truth-log", help="append every step's truth to this CSV file")
    p.add_argument("--epoch", help="the fleet's mission epoch (Unix s): simulated time is mission time, from 0")
    return p


def _truth_publisher(cfg: Config, args: argparse.Namespace, name: str) -> TruthPublisher | None:
    """The truth's publisher with ``--router``, as the simulator's identity (only it may publish truth)."""
    if not args.router:
        return None
    return TruthPublisher(process_kit.router_endpoint(cfg, args.router), cfg.runtime.fleet_id, name,
                          credentials=process_kit.credentials_for(cfg, args.credentials, SIMULATOR))


def _listen_endpoint(text: str) -> Endpoint:
    ep = parse_endpoint(text.replace("tcp:", "tcpin:", 1) if text.startswith("tcp:") else text, key="--listen")
    if ep.kind not in ("tcpin", "udpin"):
        raise ConfigError(f"--listen must be tcp:HOST:PORT or udpin:HOST:PORT, got {text!r}")
    return ep


def main(argv: Sequence[str] | None = None) -> int:
    """``fleet mavsim``: run one simulated vehicle until Ctrl-C or SIGTERM. Returns the exit code."""
    args = _parser().parse_args(argv)
    links: list[ByteLink] = []
    try:
        cfg = load_config(args.config, args.set)
        name = args.vehicle or next(iter(cfg.vehicles))
        origin = DEFAULT_SIM_ORIGIN_DEG
        if args.origin:
            try:
                lat_s, lon_s = args.origin.split(",")
                origin = (float(lat_s), float(lon_s))
            except ValueError as exc:
                raise ConfigError(f"--origin must be LAT,LON in degrees, got {args.origin!r}") from exc
        if not 1 <= args.system_id <= 255:
            raise ConfigError(f"--system-id must be in 1..255, got {args.system_id}")
        if not (math.isfinite(args.time_scale) and args.time_scale > 0):
            raise ConfigError(f"--time-scale must be > 0, got {args.time_scale}")
        sim_cfg = MavsimConfig(system_id=args.system_id, vehicle=args.vehicle_type, origin_lat_deg=origin[0],
                               origin_lon_deg=origin[1], keyframe_s=cfg.estimator.keyframe_s)
        epoch = process_kit.parse_epoch(args.epoch)
        # With the fleet's epoch: start at mission time 0, or at the next step of the mission time now.
        t0_s = 0.0 if epoch is None else start_on_mission_clock(args.time_scale * (time.time() - epoch), sim_cfg.step_s)
        state_file = Path(args.state_file) if args.state_file else None
        resumed = resume_state(state_file, time_scale=args.time_scale) if state_file else None
        seed = cfg.mission.seed if args.seed is None else args.seed
        restarts = 0 if resumed is None else 1 + int(resumed[0].t_s)  # a fresh noise stream per restart
        rng = np.random.default_rng([seed, zlib.crc32(name.encode()), restarts])
        start, mission = (resumed[0], mission_from_state(resumed[1], args.system_id, 1)) if resumed else (None, [])
        autopilot = SimulatedAutopilot(cfg, name, sim_cfg, rng, start=start, mission=mission, t0_s=t0_s)
        if resumed is not None:
            down_s = resumed[2] if epoch is None else t0_s - resumed[0].t_s  # on the mission clock: exactly
            autopilot.power_off_for(min(max(0.0, down_s), 3600.0))
        if args.listen and args.listen != "none":
            links.append(open_link(_listen_endpoint(args.listen), key="--listen"))
        for out in args.send_to:
            ep = parse_endpoint(out, key="--send-to")
            if ep.kind != "udpout":
                raise ConfigError(f"--send-to must be udpout:HOST:PORT, got {out!r}")
            links.append(open_link(ep, key="--send-to"))
        if not links:
            raise ConfigError("nothing to serve: give --listen tcp:HOST:PORT and/or --send-to udpout:HOST:PORT")
        publisher = _truth_publisher(cfg, args, name)
        truth_log = TruthLog(Path(args.truth_log)) if args.truth_log else None
    except (FleetError, OSError) as exc:
        for link in links:
            link.close()
        print(f"fleet mavsim: error: {exc}", file=sys.stderr)
        return 2

    def on_truth(truth: TruthState) -> None:
        if publisher is not None:
            publisher.offer(truth)
        if truth_log is not None:
            truth_log.write(truth, autopilot.boot_s)

    server = MavsimServer(autopilot, links, time_scale=args.time_scale, state_file=state_file,
                          on_truth=on_truth if publisher or truth_log else None, epoch_wall_s=epoch)
    where = ", ".join(_describe(link) for link in links)
    process_kit.say(f"mavsim {name}: system {args.system_id}, {where}, time scale {args.time_scale:g}"
          + (" (resumed)" if resumed else ""))
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    if publisher is not None:
        publisher.start()
    try:
        server.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        if publisher is not None:
            publisher.close()
        if truth_log is not None:
            truth_log.close()
    return 0


def start_on_mission_clock(mission_now_s: float, step_s: float) -> float:
    """Where a simulation on the mission clock starts: 0, or the first whole step after ``mission_now_s``."""
    return 0.0 if mission_now_s <= 0 else math.ceil(mission_now_s / step_s) * step_s


def _describe(link: ByteLink) -> str:
    ep = getattr(link, "endpoint", None)
    port = getattr(link, "local_port", None)
    if isinstance(ep, Endpoint) and ep.kind in ("tcpin", "udpin") and port is not None:
        return f"listening on {ep.kind}:{ep.host}:{port}"
    return f"sending to {ep}"


if __name__ == "__main__":
    sys.exit(main())
