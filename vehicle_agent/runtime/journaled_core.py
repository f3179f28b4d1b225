"""A vehicle's core behind its journal: every input is committed to the journal before the core sees it.

The core (:class:`~vehicle_agent.agent_core.VehicleCore`) is deterministic and is fed only by the calls
this class makes, always in this order, so its state is a function of the journal's records:

    start    {"heading_rad"}     VehicleCore(...); command()                                   once
    frame    a SensorFrame       on_frame(frame); command(); slot_due(t); make_packet(slot)   per keyframe
    arrival  an AcousticRx       on_arrival(rx)
    count    {"name", "n"}       not the core's: an agent counter the traffic accounting needs

:meth:`JournaledCore.resume` calls the same methods with the same values in the same order and drops what
they return, so no setpoint and no transmission goes out again; it hands every frame step to a callback
(the driver follows where its chain of keyframes ends) and every count to another. Because each record is
committed before the core acts on it, whatever the agent did before a crash (a setpoint, a packet, a map
on the dashboard) came from a state the resumed core reaches again or passes: inputs lost in a crash are
only those that had not reached the core (an arrival not yet committed counts as lost on the water; the
simulator's keyframes come again from its history).

**Checkpoints.** Every ``journal.checkpoint_every_s`` mission seconds the core (with the small state the
agent hands in) is pickled, compressed and written as the journal's checkpoint; a resume starts from it
and replays only the records after it. The mission config and the reading model are pickled by
reference (rebuilt from the config, never copied), and a checkpoint of other code is ignored, so a
checkpoint can only ever save time, never change the result (``tests/unit/vehicle_agent/runtime/
test_journaled_core.py`` checks that both paths give the same state, map cell for cell).

Not thread-safe: owned by the agent's owner thread.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

from fleet.config import Config
from fleet.errors import FleetError
from fleet.journal import Journal, JournalContents, JournalWriter, dump_state, load_state
from fleet.wire.json_form import from_json, json_schema, to_json
from fleet.wire.messages import AcousticRx
from vehicle_agent.beliefs import PositionFix, SensorFrame
from vehicle_agent.guidance import GuidanceOutput

if TYPE_CHECKING:  # GTSAM is loaded by whoever builds the core
    from vehicle_agent.agent_core import VehicleCore
    from vehicle_agent.reading_model import SingleReadingModel

__all__ = ["RECORD_SCHEMAS", "CheckpointUnusable", "FrameStep", "JournaledCore", "ResumeInfo", "frame_body",
           "frame_from_body"]

_log = logging.getLogger(__name__)

_NUMBER: Final = {"type": "number"}
_FIX: Final = {"anyOf": [{"type": "null"}, {"type": "object", "properties": {
    "t_s": _NUMBER, "east_m": _NUMBER, "north_m": _NUMBER, "sigma_m": _NUMBER},
    "required": ["t_s", "east_m", "north_m", "sigma_m"]}]}
RECORD_SCHEMAS: Final[Mapping[str, Mapping[str, Any]]] = {
    "start": {"title": "fleet.journal.start", "type": "object", "properties": {"heading_rad": _NUMBER},
              "required": ["heading_rad"]},
    "frame": {"title": "fleet.journal.frame", "type": "object", "properties": {
        "t_s": _NUMBER, "dt_s": _NUMBER, "dvl_forward_mps": _NUMBER, "dvl_left_mps": _NUMBER,
        "compass_heading_rad": _NUMBER, "depth_m": _NUMBER, "dvl_gap_s": _NUMBER, "gps": _FIX,
        "recording": {"type": ["boolean", "null"]}},
        "required": ["t_s", "dt_s", "dvl_forward_mps", "dvl_left_mps", "compass_heading_rad", "depth_m",
                     "dvl_gap_s", "gps"]},
    "arrival": json_schema(AcousticRx),
    "count": {"title": "fleet.journal.count", "type": "object",
              "properties": {"name": {"type": "string"}, "n": {"type": "integer"}}, "required": ["name", "n"]},
}
"""The JSON Schema of each record kind (the journal's MCAP channels ``/journal/<kind>``)."""


def frame_body(frame: SensorFrame) -> dict[str, Any]:
    """A keyframe as a ``frame`` record (floats written exactly: JSON keeps every bit of a double)."""
    gps = frame.gps
    return {
        "t_s": frame.t_s, "dt_s": frame.dt_s, "dvl_forward_mps": frame.dvl_body_mps[0],
        "dvl_left_mps": frame.dvl_body_mps[1], "compass_heading_rad": frame.compass_heading_rad,
        "depth_m": frame.depth_m, "dvl_gap_s": frame.dvl_gap_s, "recording": frame.recording,
        "gps": None if gps is None else {"t_s": gps.t_s, "east_m": gps.east_m, "north_m": gps.north_m,
                                         "sigma_m": gps.sigma_m},
    }


def frame_from_body(body: Mapping[str, Any]) -> SensorFrame:
    """The keyframe of a ``frame`` record."""
    g = body["gps"]
    gps = None if g is None else PositionFix(t_s=float(g["t_s"]), east_m=float(g["east_m"]),
                                             north_m=float(g["north_m"]), sigma_m=float(g["sigma_m"]))
    return SensorFrame(
        t_s=float(body["t_s"]), dt_s=float(body["dt_s"]),
        dvl_body_mps=(float(body["dvl_forward_mps"]), float(body["dvl_left_mps"])),
        compass_heading_rad=float(body["compass_heading_rad"]), depth_m=float(body["depth_m"]), gps=gps,
        dvl_gap_s=float(body["dvl_gap_s"]),
        recording=None if body.get("recording") is None else bool(body["recording"]),  # absent in older journals
    )


@dataclass(frozen=True, slots=True)
class FrameStep:
    """What one keyframe asked for: the guidance for the next keyframe (None: the survey is over) and the
    packet of the TDMA slot that starts at the frame, if one is due (``packet`` None: nothing to send)."""

    frame: SensorFrame
    out: GuidanceOutput | None
    slot: int | None
    packet: bytes | None


@dataclass(frozen=True, kw_only=True, slots=True)
class ResumeInfo:
    """What a resume did: records replayed, from which checkpoint, how long it took (wall s)."""

    records: int
    checkpoint_seq: int
    frames: int
    t_s: float
    wall_s: float
    extra: Mapping[str, Any]


class JournaledCore:
    """The core of one vehicle with its journal (None: no journal; the core is fed the same way).

    Args:
        name: The vehicle.
        cfg: The mission.
        model: The single-reading model (shared, read-only).
        journal: The vehicle's journal (locked by the caller), or None.
    """

    def __init__(self, name: str, cfg: Config, model: SingleReadingModel, *, journal: Journal | None) -> None:
        self.name = name
        self.cfg = cfg
        self.model = model
        self.journal = journal
        self._writer: JournalWriter | None = None
        self._core: VehicleCore | None = None
        self._next_checkpoint_s = cfg.journal.checkpoint_every_s
        self.checkpoints = 0
        self.checkpoint_bytes = 0

    @property
    def core(self) -> VehicleCore:
        if self._core is None:
            raise FleetError(f"agent {self.name}: the core is not started")
        return self._core

    @property
    def started(self) -> bool:
        return self._core is not None

    @property
    def journal_bytes(self) -> int:
        return self._writer.bytes_written if self._writer is not None else 0

    # ------------------------------------------------------------------------------------- writing

    def open(self, *, first_seq: int, epoch_wall_s: float | None) -> None:
        """Start this run's segment of the journal (after a resume: after the records replayed)."""
        if self.journal is not None and self._writer is None:
            self._writer = self.journal.open_writer(
                first_seq=first_seq, epoch_wall_s=epoch_wall_s, schemas=RECORD_SCHEMAS,
                fsync_interval_s=self.cfg.journal.fsync_interval_s)

    def _append(self, kind: str, body: Mapping[str, Any], t_s: float, *, commit: bool = True) -> None:
        if self._writer is None:
            return
        self._writer.append(kind, body, log_time_ns=round(max(0.0, t_s) * 1e9) if math.isfinite(t_s) else 0)
        if commit:
            self._writer.commit()

    def commit(self) -> None:
        """Hand every record so far to the operating system (and fsync when its interval is over)."""
        if self._writer is not None:
            self._writer.commit()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # ------------------------------------------------------------------------------------- the core's inputs

    def _build(self, heading_rad: float) -> GuidanceOutput | None:
        from vehicle_agent.agent_core import VehicleCore

        self._core = VehicleCore(self.name, self.cfg, self.model, initial_heading_rad=heading_rad)
        return self._core.command()

    def start(self, heading_rad: float) -> GuidanceOutput | None:
        """Build the core from the vehicle's initial compass heading (rad); its first guidance."""
        self._append("start", {"heading_rad": heading_rad}, 0.0)
        return self._build(heading_rad)

    def _step(self, frame: SensorFrame) -> tuple[GuidanceOutput | None, int | None, bytes | None]:
        core = self.core
        core.on_frame(frame)
        out = core.command()
        slot = core.slot_due(frame.t_s)
        packet = core.make_packet(slot) if slot is not None else None
        return out, slot, packet

    def frame(self, frame: SensorFrame) -> FrameStep:
        """One keyframe: journal it, then the core's step (estimate, guidance, the slot's packet)."""
        self._append("frame", frame_body(frame), frame.t_s)
        out, slot, packet = self._step(frame)
        return FrameStep(frame, out, slot, packet)

    def arrival(self, rx: AcousticRx) -> None:
        """An acoustic arrival for the core."""
        self._append("arrival", to_json(rx), rx.arrival_time_s)
        self.core.on_arrival(rx)

    def count(self, name: str, n: int = 1, *, commit: bool = False) -> None:
        """Journal an agent counter the traffic accounting needs (committed with the next commit unless
        ``commit``)."""
        self._append("count", {"name": name, "n": n}, self.core.t_s if self.started else 0.0, commit=commit)

    # ------------------------------------------------------------------------------------- checkpoints

    def checkpoint_due(self) -> bool:
        every = self.cfg.journal.checkpoint_every_s
        return self._writer is not None and every > 0 and self.started and self.core.t_s >= self._next_checkpoint_s

    def checkpoint(self, extra: Mapping[str, Any]) -> int:
        """Write a checkpoint of the core and ``extra`` after every record so far; its size (bytes)."""
        assert self.journal is not None and self._writer is not None
        state = dump_state({"core": self.core, "extra": dict(extra)}, self.cfg, {"model": self.model})
        self._writer.commit(force_fsync=True)  # the records it covers are on the disk before it
        size = self.journal.write_checkpoint(self._writer.seq, state)
        self._set_next_checkpoint()
        self.checkpoints += 1
        self.checkpoint_bytes = size
        return size

    def _set_next_checkpoint(self) -> None:
        every = self.cfg.journal.checkpoint_every_s
        if every > 0:
            self._next_checkpoint_s = (math.floor(self.core.t_s / every) + 1) * every

    def _restore(self, data: bytes) -> dict[str, Any]:
        state: dict[str, Any] = load_state(data, self.cfg, {"model": self.model})
        self._core = state["core"]
        self._set_next_checkpoint()
        return dict(state["extra"])

    # ------------------------------------------------------------------------------------- resuming

    def resume(
        self,
        contents: JournalContents,
        *,
        on_step: Callable[[FrameStep], None],
        on_count: Callable[[str, int], None],
        on_checkpoint: Callable[[Mapping[str, Any]], None],
    ) -> ResumeInfo:
        """Bring the core to the state the journal describes (nothing is journaled or sent meanwhile):
        from the checkpoint (handing its ``extra`` to ``on_checkpoint``), then every record after it.

        Raises:
            CheckpointUnusable: The checkpoint does not load (read the journal without it and resume again).
            FleetError: The journal does not start with the core's start (one line).
        """
        t0 = time.perf_counter()
        extra: dict[str, Any] = {}
        if contents.checkpoint is not None:
            try:
                extra = self._restore(contents.checkpoint)
            except Exception as exc:  # a checkpoint is only an accelerator: replay everything instead
                self._core = None
                raise CheckpointUnusable(f"checkpoint does not load ({type(exc).__name__}: {exc})") from exc
            on_checkpoint(extra)
        frames = 0
        for rec in contents.records:
            if rec.kind == "start":
                self._build(float(rec.body["heading_rad"]))
            elif rec.kind == "frame":
                frame = frame_from_body(rec.body)
                out, slot, packet = self._step(frame)
                on_step(FrameStep(frame, out, slot, packet))
                frames += 1
            elif rec.kind == "arrival":
                self.core.on_arrival(from_json(rec.body, AcousticRx))
            elif rec.kind == "count":
                on_count(str(rec.body["name"]), int(rec.body["n"]))
        if self._core is None:
            raise FleetError(f"agent {self.name}: the journal has no start record")
        self._set_next_checkpoint()
        return ResumeInfo(records=len(contents.records), checkpoint_seq=contents.checkpoint_seq, frames=frames,
                          t_s=self.core.t_s, wall_s=time.perf_counter() - t0, extra=extra)


class CheckpointUnusable(FleetError):
    """A checkpoint that does not unpickle (the caller replays the whole journal instead)."""
