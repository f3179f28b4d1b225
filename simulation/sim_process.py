"""``fleet sim``: the simulated vehicles of a distributed fleet, stepped in mission time over Zenoh.

One :class:`~simulation.vehicle.VehicleSimulator` per vehicle with ``driver = "sim"``, seeded exactly as the
in-process runner seeds them (:func:`fleet.seeds.vehicle_rngs`, one stream per vehicle in
config order). Every keyframe interval, on the shared mission clock, each vehicle is stepped under the
newest :class:`~fleet.wire.messages.Setpoint` its agent sent (the last setpoint is held, as an autopilot
holds it; before the first one the vehicle waits at the surface), then its
:class:`~fleet.wire.messages.SimFrame` goes to the agent and its :class:`~fleet.wire.messages.Truth`
to the emulator (time of flight) and the dashboard. A setpoint computed for an earlier interval than the
one being stepped is a missed deadline, counted per vehicle (``late_guidance``, and by how many keyframes
in ``late_by_keyframes``). A vehicle with ``gps = false`` gets no fix, as in the in-process runner.

**An agent that goes away** (its liveliness token leaves: it crashed, or the router between them did) leaves
its vehicle adrift: no propeller, at its depth, carried by the current, as a real vehicle whose computer
stopped sending setpoints (counted ``adrift_steps``). It flies again on the first setpoint computed for a
keyframe at most ``_FRESH_KEYFRAMES`` old; older ones (a restarted agent catching up on the history) are
dropped and counted ``stale_guidance``. Setpoints are ordered by the keyframe they were computed for, then
by the agent's counter (a resend); while adrift any fresh one is taken, so a restarted agent, whose
counter starts again at 1, steers at once.

Pacing: keyframe ``k`` is stepped at the wall time of mission time ``k * keyframe_s``, an absolute
deadline (a slow step does not push the later ones back; when behind, the simulator steps at once and
counts ``behind_steps``). Each step publishes every vehicle's frame first and only then records the
ground-truth coverage, so an agent gets its frame as early as possible. The simulator measures, per
vehicle, the wall time from publishing a frame to receiving the setpoint computed from it
(``timing_ms.response``: the agent's whole turnaround, both Zenoh hops included) and how late each step
started after its deadline (``stats.timing_ms.step_lateness``).

The simulator keeps each vehicle's keyframes and serves them on ``sim/history/<name>/<first>``, so an
agent that joins late or lost the router catches up without a gap. The history starts with keyframe 0,
the vehicle as it is at mission time 0 (no motion): its compass heading is the one the agent's core
starts from, as the in-process runner starts it from the simulator's compass. It records the ground-truth coverage
(:class:`~vehicle_agent.truth_coverage.TruthCoverage`) while the agent's guidance says the sonar is
recording, and stops a vehicle when its agent reports the survey finished. At the end (every vehicle
finished, the mission's time limit, or SIGINT/SIGTERM) it writes into ``--out``: ``sim.json`` (per
vehicle: path length, truth metrics, final true state, deadline counters) and ``sim_<name>.npz``
(``truth_confidence`` (nx, ny) float32 and ``track`` (n, 3) ``[t_s, east_m, north_m]``, start included).

Concurrency: one owner thread (the caller of :meth:`FleetSimulator.run`) owns the simulators and the
truth maps. The guidance callback only appends the payload and its wall arrival time to a bounded
mailbox per vehicle (``_mail_lock`` guards the mailboxes); the history queryable reads the frame history
under ``_history_lock``.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from fleet import process_kit
from fleet.clock import Clock
from fleet.config import Config
from fleet.credentials import Credentials
from fleet.identities import SIMULATOR
from fleet.journal import (
    Journal,
    JournalContents,
    JournalIdentity,
    JournalWriter,
    code_fingerprint,
    dump_state,
    load_state,
    mission_id,
    open_journal,
)
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.seeds import vehicle_rngs
from fleet.transport.port import Handle, Transport, TransportError
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import FrameBatch, Setpoint, SimFrame, Truth
from simulation.vehicle import HelmCommand, TruthState, VehicleSimulator
from vehicle_agent.drivers.sim import frame_to_message
from vehicle_agent.truth_coverage import TruthCoverage
from vehicle_agent.workspace import Workspace

__all__ = ["FleetSimulator", "main"]

_log = logging.getLogger(__name__)

_HISTORY_BATCH = 256  # frames per history reply (a reply stays well under Zenoh's batch sizes)
SEQ_SLACK: Final = 16
"""How far beyond its keyframes a vehicle's setpoint ``seq`` may be: an agent sends one setpoint before its
first keyframe, one per keyframe and one at the finish (a resend repeats its ``seq``), so a legitimate
``seq`` is at most the keyframes stepped + 2. One far beyond would make every later real one look old."""
_FRESH_KEYFRAMES = 5  # how old a setpoint may be and still end a drift (keyframes)
_CMD: Final = {"type": "array", "prefixItems": [{"type": "number"}, {"type": "number"}, {"type": "boolean"},
                                                 {"type": "boolean"}, {"enum": ["agent", "held", "adrift"]}]}
_RECORD_SCHEMAS: Final = {
    "step": {"title": "fleet.journal.sim_step", "type": "object", "properties": {
        "k": {"type": "integer"}, "cmd": {"type": "object", "additionalProperties": _CMD},
        "finished": {"type": "object", "additionalProperties": {"type": "integer"}}},
        "required": ["k", "cmd", "finished"]},
    "finish": {"title": "fleet.journal.sim_finish", "type": "object",
               "properties": {"name": {"type": "string"}, "index": {"type": "integer"}}, "required": ["name", "index"]},
}
"""The simulator's journal: per keyframe step, what each vehicle flew (yaw, speed, surface, recording, and
whether its agent commanded it, it waited at the surface for one, or it was adrift), and finishes."""


@dataclass
class _Vehicle:
    name: str
    sim: VehicleSimulator
    truth: TruthCoverage
    prev: TruthState
    track: list[tuple[float, float, float]]
    history: collections.deque[SimFrame]
    gps: bool = True
    index: int = 0
    finished_index: int | None = None
    stats: Counter[str] = field(default_factory=Counter)
    late_by: Counter[int] = field(default_factory=Counter)
    timing: process_kit.Durations = field(default_factory=process_kit.Durations)
    published_wall: dict[int, float] = field(default_factory=dict)  # frame index -> wall time published
    adrift: bool = False  # its agent went away: no setpoint is flown until a fresh one comes


class FleetSimulator:
    """Every sim-driven vehicle of the fleet, stepped on the mission clock; a context manager.

    Args:
        cfg: The mission.
        transport: The simulator's session (a shoreside peer; not closed here).
        keys: The fleet's key expressions.
        clock: The shared mission clock.
        strict: Rejections raise (None: from ``FLEET_STRICT``).
        journal: The simulator's journal, locked by the caller (None: none).
    """

    def __init__(
        self, cfg: Config, transport: Transport, keys: FleetKeys, clock: Clock, *, strict: bool | None = None,
        journal: Journal | None = None,
    ) -> None:
        from vehicle_agent.sensor_curve import SensorCurve

        self.cfg = cfg
        self._transport = transport
        self._keys = keys
        self._clock = clock
        self._dt_s = cfg.estimator.keyframe_s
        curve = SensorCurve.from_config(cfg)
        rngs = vehicle_rngs(cfg)
        max_frames = math.ceil(cfg.mission.max_duration_s / self._dt_s) + 16
        self.vehicles: dict[str, _Vehicle] = {}
        for name, v in cfg.vehicles.items():
            if v.driver != "sim":
                continue
            sim = VehicleSimulator.from_config(cfg, v, rngs[name])  # as the in-process runner
            ws = Workspace.from_polygon(v.polygon, cfg.coverage.cell_m)
            t = sim.truth
            self.vehicles[name] = _Vehicle(
                name=name,
                sim=sim,
                truth=TruthCoverage(curve, ws, cfg.coverage.w_th),
                prev=t,
                track=[(t.t_s, t.east_m, t.north_m)],
                history=collections.deque(maxlen=max_frames),
                gps=v.gps,
            )
            self.vehicles[name].history.append(SimFrame(
                vehicle=name, index=0, t_s=t.t_s, dt_s=self._dt_s, dvl_forward_mps=0.0, dvl_left_mps=0.0,
                compass_heading_rad=sim.compass_heading_rad, depth_m=t.depth_m, gps=None,
            ))
        self.rejections = RejectionCounter("simulator", strict=strict)
        self._decoder = MessageDecoder("simulator", rejections=self.rejections)
        self._mail_lock = threading.Lock()  # guards _mail and _inbox_bad
        self._mail: dict[str, collections.deque[tuple[float, bytes]]] = {
            n: collections.deque(maxlen=64) for n in self.vehicles
        }
        self._inbox_bad: Counter[str] = Counter()
        self._left: dict[str, float] = {}  # agent -> wall time its liveliness token left (_mail_lock)
        self._agent_keys = {keys.alive("agent", n): n for n in self.vehicles}
        self._latest: dict[str, Setpoint] = {}
        self._history_lock = threading.Lock()  # guards every vehicle's history deque
        self._handles: list[Handle] = []
        self.stats: Counter[str] = Counter()
        self.timing = process_kit.Durations()
        self._journal_folder = journal
        self._journal: JournalWriter | None = None
        self._next_checkpoint_s = cfg.journal.checkpoint_every_s
        self.resumed_frames = 0

    # --------------------------------------------------------------------------------- journal

    def open_journal(self, *, first_seq: int, epoch_wall_s: float | None) -> None:
        """Start this run's segment of the journal (after a resume: after the records replayed)."""
        if self._journal_folder is not None:
            self._journal = self._journal_folder.open_writer(
                first_seq=first_seq, epoch_wall_s=epoch_wall_s, schemas=_RECORD_SCHEMAS,
                fsync_interval_s=self.cfg.journal.fsync_interval_s)

    def resume(self, contents: JournalContents) -> int:
        """Step every vehicle again as the journal says, publishing nothing (the truth, the truth map and the
        keyframe history as they were); the keyframes replayed. Before :meth:`start`."""
        if contents.checkpoint is not None:
            state = load_state(contents.checkpoint, self.cfg)
            self.vehicles, self._latest = state["vehicles"], state["latest"]
            self.stats.update(state["stats"])
        frames = 0
        for rec in contents.records:
            if rec.kind == "finish":
                self.vehicles[str(rec.body["name"])].finished_index = int(rec.body["index"])
                continue
            k = int(rec.body["k"])
            for name, idx in rec.body["finished"].items():
                self.vehicles[name].finished_index = int(idx)
            cmds: dict[str, list[Any]] = rec.body["cmd"]
            self._record_truth(k, [self._advance(name, k, c, publish=False) for name, c in cmds.items()])
            for name, c in cmds.items():
                self._held_from(name, k, c)
            frames += len(cmds)
        self.resumed_frames = frames
        return frames

    def _held_from(self, name: str, k: int, c: list[Any]) -> None:
        """The setpoint a replayed command came from, held again until its agent sends a newer one."""
        v = self.vehicles[name]
        v.adrift = c[4] == "adrift"
        if c[4] != "held":
            self._latest[name] = Setpoint(vehicle=name, t_s=(k - 1) * self._dt_s, seq=0, yaw_rad=float(c[0]),
                                          speed_mps=float(c[1]), surface=bool(c[2]), recording=bool(c[3]))

    def _maybe_checkpoint(self) -> None:
        every = self.cfg.journal.checkpoint_every_s
        folder, w = self._journal_folder, self._journal
        if folder is None or w is None or every <= 0 or not self.vehicles:
            return
        t = max(v.index for v in self.vehicles.values()) * self._dt_s
        if t < self._next_checkpoint_s:
            return
        t0 = time.perf_counter()
        with self._history_lock:
            state = dump_state({"vehicles": self.vehicles, "latest": self._latest, "stats": self.stats}, self.cfg)
        w.commit(force_fsync=True)
        folder.write_checkpoint(w.seq, state)
        self._next_checkpoint_s = (math.floor(t / every) + 1) * every
        self.timing.add("checkpoint", time.perf_counter() - t0)

    def close_journal(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None

    # --------------------------------------------------------------------------------- lifecycle

    def start(self) -> FleetSimulator:
        t = self._transport
        self._handles.append(t.subscribe(self._keys.all_setpoints, self._on_setpoint))
        self._handles.append(t.liveliness_subscribe(self._keys.alive_expr("agent"), lambda key: None, self._on_leave))
        for name in self.vehicles:
            self._handles.append(t.declare_queryable(self._keys.sim_history_expr(name), self._history_reply))
        self._handles.append(t.declare_liveliness(self._keys.alive("sim", "sim")))
        return self

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles.clear()

    def __enter__(self) -> FleetSimulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------------------------- callbacks

    def _on_setpoint(self, key: str, payload: bytes) -> None:
        name = self._keys.parse_vehicle(key)
        with self._mail_lock:
            box = self._mail.get(name) if name is not None else None
            if box is None:
                self._inbox_bad["guidance_unknown_vehicle"] += 1
                return
            if len(box) == box.maxlen:  # the oldest goes: counted (a flood, or the owner far behind)
                self._inbox_bad["guidance_mailbox_full"] += 1
            box.append((time.time(), payload))  # bounded: the owner keeps the newest by seq

    def _on_leave(self, key: str) -> None:
        name = self._agent_keys.get(key)
        if name is not None:
            with self._mail_lock:
                self._left[name] = time.time()

    def _history_reply(self, selector: str) -> list[tuple[str, bytes]]:
        parsed = self._keys.parse_history_index(selector)
        if parsed is None or parsed[0] not in self.vehicles:
            return []
        name, first = parsed
        with self._history_lock:
            hist = self.vehicles[name].history
            latest = hist[-1].index if hist else 0
            oldest = hist[0].index if hist else 1
            start = max(0, first - oldest)
            frames = tuple(hist[i] for i in range(start, min(len(hist), start + _HISTORY_BATCH)))
        batch = FrameBatch(vehicle=name, first_index=first, frames=frames, latest_index=latest)
        return [(self._keys.sim_history(name, first), encode(batch))]

    # --------------------------------------------------------------------------------- stepping

    def _take_guidance(self) -> None:
        with self._mail_lock:
            mail = [(name, p) for name, box in self._mail.items() for p in box]
            for box in self._mail.values():
                box.clear()
            left, self._left = self._left, {}
        # Mail from before an agent left is flown as usual; from then on its vehicle is adrift.
        before = [(n, m) for n, m in mail if m[0] < left.get(n, math.inf)]
        self._take_setpoints(before)
        for name in left:
            v = self.vehicles[name]
            if v.finished_index is None and not v.adrift:
                v.adrift = True
                v.stats["agent_left"] += 1
        self._take_setpoints([(n, m) for n, m in mail if m[0] >= left.get(n, math.inf)])

    def _take_setpoints(self, mail: list[tuple[str, tuple[float, bytes]]]) -> None:
        for name, (received_wall, payload) in mail:
            msg = self._decoder.decode(payload, Setpoint)
            if msg is None:
                continue
            if msg.vehicle != name:
                self.rejections.reject("guidance_vehicle_mismatch", f"{msg.vehicle!r} on {name!r}'s key")
                continue
            old = self._latest.get(name)
            v = self.vehicles[name]
            if old is not None and old.finished:
                continue
            if not all(math.isfinite(x) for x in (msg.yaw_rad, msg.speed_mps, msg.t_s)) or not 0 <= msg.speed_mps <= 10:
                self.rejections.reject("guidance_out_of_range", f"{msg!r}")
                continue
            if msg.seq > v.index + SEQ_SLACK or msg.t_s > (v.index + 1) * self._dt_s + 1e-6:
                self.rejections.reject(
                    "guidance_from_the_future", f"seq {msg.seq} for t {msg.t_s:g} s at keyframe {v.index}"
                )
                continue
            if not v.adrift and old is not None and (msg.t_s, msg.seq) <= (old.t_s, old.seq):
                continue  # older than what is flown (a restarted agent's counter starts again: see adrift)
            if v.adrift and not msg.finished and msg.t_s < (v.index - _FRESH_KEYFRAMES) * self._dt_s - 1e-6:
                v.stats["stale_guidance"] += 1
                continue
            v.adrift = False  # a fresh setpoint from whoever steers it now
            self._latest[name] = msg
            sent = v.published_wall.pop(round(msg.t_s / self._dt_s), None)
            if sent is not None and not msg.finished:
                v.timing.add("response", received_wall - sent)

    @property
    def all_finished(self) -> bool:
        return all(v.finished_index is not None for v in self.vehicles.values())

    def step(self, k: int) -> None:
        """Step every running vehicle over keyframe interval ``k`` (ending at ``k * keyframe_s``).

        The commands are journaled first; every vehicle's frame (and truth) is published before the
        ground-truth coverage is recorded.
        """
        self._take_guidance()
        cmds, finished = self._commands(k)
        if self._journal is not None:
            self._journal.append("step", {"k": k, "cmd": cmds, "finished": finished}, log_time_ns=round(k * self._dt_s * 1e9))
            self._journal.commit()
        stepped = [self._advance(name, k, c, publish=True) for name, c in cmds.items()]
        self._record_truth(k, stepped)
        self._maybe_checkpoint()

    def _commands(self, k: int) -> tuple[dict[str, list[Any]], dict[str, int]]:
        """What each running vehicle flies over interval ``k``: ``[yaw, speed, surface, recording, mode]``
        (mode ``agent``, ``held`` (no setpoint yet: at the surface) or ``adrift``); and the vehicles whose
        agent said it finished, with the keyframe they finished at."""
        t_start = (k - 1) * self._dt_s
        cmds: dict[str, list[Any]] = {}
        finished: dict[str, int] = {}
        for name, v in self.vehicles.items():
            if v.finished_index is not None:
                continue
            g = self._latest.get(name)
            if g is not None and g.finished:
                v.finished_index = finished[name] = max(0, min(v.index, round(g.t_s / self._dt_s)))
                continue
            if g is None:
                cmds[name] = [v.prev.yaw_rad, 0.0, True, False, "held"]  # waiting for its agent, at the surface
                v.stats["held_no_guidance"] += 1
            elif v.adrift:
                cmds[name] = [v.prev.yaw_rad, 0.0, g.surface, False, "adrift"]  # no propeller: the current carries it
                v.stats["adrift_steps"] += 1
            else:
                cmds[name] = [g.yaw_rad, g.speed_mps, g.surface, g.recording, "agent"]
                if g.t_s < t_start - 1e-6:
                    v.stats["late_guidance"] += 1
                    v.late_by[round((t_start - g.t_s) / self._dt_s)] += 1
        return cmds, finished

    def _advance(self, name: str, k: int, c: list[Any], *, publish: bool) -> tuple[_Vehicle, TruthState, bool]:
        """One vehicle over interval ``k`` under command ``c``; its frame into the history (and out)."""
        v = self.vehicles[name]
        frame = v.sim.step(self._dt_s, HelmCommand(float(c[0]), float(c[1]), bool(c[2])))
        if not v.gps and frame.gps is not None:  # as the in-process runner: this GPS never gives a fix
            frame = replace(frame, gps=None)
        frame = replace(frame, recording=bool(c[3]))  # what the sonar did, which the truth map records
        v.index = k
        now = v.sim.truth
        msg = frame_to_message(name, k, frame)
        with self._history_lock:
            v.history.append(msg)
        v.stats["frames"] += 1
        if publish:
            self._publish_frame(v, k, msg, now)
        return v, now, bool(c[3])

    def _publish_frame(self, v: _Vehicle, k: int, msg: SimFrame, now: TruthState) -> None:
        try:
            self._transport.publish(self._keys.sim_frames(v.name), encode(msg), reliable=True)
            v.published_wall[k] = time.time()
            truth = Truth(
                vehicle=v.name, t_s=now.t_s, east_m=now.east_m, north_m=now.north_m, depth_m=now.depth_m,
                heading_rad=now.yaw_rad,
            )
            self._transport.publish(self._keys.truth(v.name), encode(truth), reliable=False)
        except TransportError as exc:  # the router is away: the history keeps the frame
            v.stats["publish_failed"] += 1
            _log.debug("publish for %s failed: %s", v.name, exc)

    def _record_truth(self, k: int, stepped: list[tuple[_Vehicle, TruthState, bool]]) -> None:
        for v, now, recording in stepped:
            if recording:
                v.stats["recording_steps"] += 1
                p = v.prev
                v.truth.record_segment(p.east_m, p.north_m, p.yaw_rad, now.east_m, now.north_m, now.yaw_rad)
            v.prev = now
            v.track.append((now.t_s, now.east_m, now.north_m))
            for old in [i for i in v.published_wall if i < k - 64]:  # setpoints that never came back
                del v.published_wall[old]

    def run(self, stop: threading.Event, *, finish_wait_s: float = 5.0) -> None:
        """Step on the mission clock until every vehicle finished, the time limit, or ``stop``.

        At the time limit, wait at most ``finish_wait_s`` (wall) for the finish of an agent running behind.
        """
        k = max(v.index for v in self.vehicles.values()) + 1 if self.vehicles else 1
        limit = self.cfg.mission.max_duration_s + 60.0 * self._dt_s
        while not stop.is_set() and not self.all_finished and k * self._dt_s <= limit:
            t_k = k * self._dt_s
            if not self._clock.sleep_until(t_k, stop):
                break
            late_s = self._clock.now_s() - t_k
            if late_s > self._dt_s:
                self.stats["behind_steps"] += 1
            scale = getattr(self._clock, "scale", None)
            if scale:
                self.timing.add("step_lateness", max(0.0, late_s) / scale)
            t0 = time.perf_counter()
            self.step(k)
            self.timing.add("step", time.perf_counter() - t0)
            k += 1
        # At the time limit an agent that runs behind may still be finishing: wait a little for its finish.
        deadline = time.monotonic() + (finish_wait_s if not stop.is_set() else 0.0)
        while True:
            self._take_guidance()
            for name, v in self.vehicles.items():  # a finish that arrived after the last step
                g = self._latest.get(name)
                if v.finished_index is None and g is not None and g.finished:
                    v.finished_index = max(0, min(v.index, round(g.t_s / self._dt_s)))
                    if self._journal is not None:
                        self._journal.append("finish", {"name": name, "index": v.finished_index})
                        self._journal.commit()
            if self.all_finished or time.monotonic() >= deadline or stop.wait(0.02):
                break

    # --------------------------------------------------------------------------------- results

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "vehicles": {},
            "stats": {**dict(self.stats), "timing_ms": self.timing.summary()},
            "rejected": self.rejections.as_dict(),
        }
        with self._mail_lock:
            out["callback_drops"] = dict(self._inbox_bad)
        for name, v in self.vehicles.items():
            track = self._track(v)
            path = float(np.hypot(np.diff(track[:, 1]), np.diff(track[:, 2])).sum()) if len(track) > 1 else 0.0
            out["vehicles"][name] = {
                "path_length_m": path,
                "frames": v.index,
                "finished_index": v.finished_index,
                "truth": {"fraction_covered": v.truth.fraction_covered(), "mean_confidence": v.truth.mean_confidence()},
                "final_truth": {"t_s": float(track[-1, 0]), "east_m": float(track[-1, 1]), "north_m": float(track[-1, 2])},
                "stats": {
                    **dict(sorted(v.stats.items())),
                    "late_by_keyframes": {str(n): c for n, c in sorted(v.late_by.items())},
                    "timing_ms": v.timing.summary(),
                },
            }
        return out

    def _track(self, v: _Vehicle) -> np.ndarray[Any, np.dtype[np.float64]]:
        end = len(v.track) if v.finished_index is None else v.finished_index + 1
        return np.asarray(v.track[:end], dtype=np.float64).reshape(-1, 3)

    def write(self, out: Path) -> dict[str, Any]:
        """Write ``sim.json`` and one ``sim_<name>.npz`` per vehicle into ``out``; the summary."""
        out.mkdir(parents=True, exist_ok=True)
        summary = self.summary()
        for name, v in self.vehicles.items():
            np.savez(out / f"sim_{name}.npz", truth_confidence=v.truth.confidence, track=self._track(v))
        (out / "sim.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        return summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet sim", description="The simulated vehicles of the fleet (truth and sensors), over Zenoh."
    )
    process_kit.add_common_args(p)
    p.add_argument("--journal", help="the simulator's journal folder (default OUT/journal/sim)")
    p.add_argument("--fresh", action="store_true",
                   help="set an existing journal aside (renamed, never deleted) and start the vehicles anew")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    cfg = process_kit.config_from_args(args)
    keys = FleetKeys(cfg.runtime.fleet_id)
    ep = process_kit.router_endpoint(cfg, args.router)
    epoch = process_kit.parse_epoch(args.epoch)
    out = process_kit.out_dir(args.out)
    names = [n for n, v in cfg.vehicles.items() if v.driver == "sim"]
    if not names:
        process_kit.say("fleet sim: no vehicle of this config has driver = \"sim\"; nothing to simulate")
        return 0
    credentials = process_kit.credentials_for(cfg, args.credentials, SIMULATOR)
    folder = Path(args.journal) if args.journal else (out / "journal" / "sim" if out is not None else None)
    journal, contents, epoch = open_journal(
        cfg, JournalIdentity(kind="sim", name="sim", mission=mission_id(cfg)), folder,
        code=code_fingerprint("fleet", "simulation", "vehicle_agent"), fresh=args.fresh, epoch_wall_s=epoch,
        say=process_kit.say)
    try:
        return _simulate(cfg, keys, ep, epoch, out, names, journal, contents, args, credentials)
    finally:
        if journal is not None:
            journal.unlock()


def _simulate(cfg: Config, keys: FleetKeys, ep: str, epoch: float | None, out: Path | None, names: list[str],
              journal: Journal | None, contents: JournalContents | None, args: argparse.Namespace,
              credentials: Credentials | None) -> int:
    from fleet.transport.zenoh_config import shore_config
    from fleet.transport.zenoh_transport import ZenohTransport

    with process_kit.StopOnSignal() as sig, ZenohTransport(
        shore_config(router=ep, name="sim", shared_memory=cfg.runtime.shared_memory, credentials=credentials,
                     lease_ms=cfg.runtime.link_lease_ms),
        name="sim",
    ) as transport:
        if epoch is None:
            process_kit.say(f"sim: waiting for the mission clock from the emulator at {ep}")
            clock = process_kit.fetch_clock(transport, keys, sig.event)
            if clock is None:
                return 130
        else:
            clock = process_kit.clock_from_epoch(cfg, epoch)
        process_kit.say(f"sim: {', '.join(names)} at {clock.scale:g}x real time, router {ep}")
        sim = FleetSimulator(cfg, transport, keys, clock, journal=journal)
        if contents is not None:
            t0 = time.perf_counter()
            frames = sim.resume(contents)
            process_kit.say(f"sim: resumed from its journal: {contents.total - contents.checkpoint_seq} records, "
                            f"{frames} keyframes stepped again in {time.perf_counter() - t0:.2f} s")
        sim.open_journal(first_seq=contents.total if contents is not None else 0, epoch_wall_s=clock.epoch_wall_s)
        try:
            with sim:
                sim.run(sig.event)
        finally:
            sim.close_journal()
        summary = sim.write(out) if out is not None else sim.summary()
    for name, v in summary["vehicles"].items():
        process_kit.say(
            f"sim {name}: {v['frames']} keyframes, path {v['path_length_m']:.0f} m, truth covered "
            f"{v['truth']['fraction_covered']:.3f}, late guidance {v['stats'].get('late_guidance', 0)}"
        )
    return 0
