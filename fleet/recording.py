"""A mission's recording: what was said on the fleet's bus, in one MCAP file that Foxglove opens.

Channels (schema encoding ``jsonschema``, message encoding ``json``):

    /<key>                    one per Zenoh key heard, e.g. /fleet/two/vehicle/auv1/telemetry/map: the
                              message's JSON form (fleet.wire.json_form) with its schema fleet.<Message>
    /<vehicle>/coverage       foxglove.Grid          the coverage map (p_covered, mean_confidence)
    /<vehicle>/trajectory     foxglove.PosesInFrame  the smoothed trajectory
    /<vehicle>/pose_graph     foxglove.SceneUpdate   trajectory, teammates' poses, ranges, odometry factors
    /<vehicle>/plan           foxglove.SceneUpdate   the planned legs
    /<vehicle>/estimate       foxglove.PoseInFrame   the vehicle's current estimate
    /<vehicle>/truth          foxglove.PoseInFrame   the simulator's truth
    /acoustic/log             foxglove.Log           one line per acoustic event
    /fleet/log                foxglove.Log           faults applied, processes joining and leaving

Times: every message's log time is the mission epoch plus its mission time (``t_s``, or the event's
``published_s``, or the faults' ``applied_at_s``), in ns: Foxglove plays a mission at its own pace
whatever the time scale it ran at, with real dates. The publish time is the wall time it was heard.
A metadata record ``fleet.recording`` names the mission (name, fleet id, fingerprint, epoch, time scale,
vehicles, format) and the config file rides along as the attachment ``mission.toml``.

**Crashes.** Messages are written in zstd chunks, each closed at most every ``flush_s`` wall seconds, so a
recorder killed mid-mission keeps everything up to its last flush. A recorder started again on the same
file (``fleet up`` restarts a crashed one) copies the old file's whole records into a new file, renames
it over the old one and carries on; a file of another mission, or one that is not a recording, is
refused with one line. :class:`RecordingReader` reads a finished file through its index and an
unfinished one by salvaging its records in order (a message that does not decode is counted, never
fatal).

Not thread-safe: a writer or reader belongs to one thread.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from fleet import foxglove
from fleet.errors import FleetError
from fleet.wire.json_form import from_json, json_schema, to_json
from fleet.wire.messages import (
    MESSAGE_TYPES,
    FaultsApplied,
    MapImage,
    Message,
    PacketEvent,
    Plan,
    PoseGraph,
    Status,
    Truth,
)

__all__ = ["RECORDING_FORMAT", "RecordingError", "RecordingMeta", "RecordingReader", "RecordingWriter", "mission_t_s"]

_log = logging.getLogger(__name__)

RECORDING_FORMAT: Final = 1
_META: Final = "fleet.recording"
_MAGIC: Final = b"\x89MCAP0\r\n"
_BY_TITLE: Final = {f"fleet.{cls.__name__}": cls for cls in MESSAGE_TYPES}


class RecordingError(FleetError):
    """A file that cannot be recorded into or read as a recording (one line saying why)."""


@dataclass(frozen=True, kw_only=True)
class RecordingMeta:
    """Which mission a recording is of."""

    mission: str
    mission_id: str
    fleet_id: str
    epoch_wall_s: float
    time_scale: float
    vehicles: tuple[str, ...]
    overrides: tuple[str, ...] = ()  # the --set overrides the mission ran with (over mission.toml)
    format: int = RECORDING_FORMAT

    def as_metadata(self) -> dict[str, str]:
        return {"format": str(self.format), "mission": self.mission, "mission_id": self.mission_id,
                "fleet_id": self.fleet_id, "epoch_wall_s": repr(self.epoch_wall_s),
                "time_scale": repr(self.time_scale), "vehicles": ",".join(self.vehicles),
                "overrides": json.dumps(list(self.overrides))}

    @classmethod
    def from_metadata(cls, m: Mapping[str, str]) -> RecordingMeta:
        try:
            return cls(mission=m["mission"], mission_id=m["mission_id"], fleet_id=m["fleet_id"],
                       epoch_wall_s=float(m["epoch_wall_s"]), time_scale=float(m["time_scale"]),
                       vehicles=tuple(v for v in m["vehicles"].split(",") if v), format=int(m["format"]),
                       overrides=tuple(json.loads(m.get("overrides", "[]"))))
        except (KeyError, ValueError, TypeError) as exc:
            raise RecordingError(f"the recording's {_META} record is incomplete: {exc}") from exc


def mission_t_s(msg: Message) -> float | None:
    """The mission time a message is about (None: it has none)."""
    if isinstance(msg, PacketEvent):
        return msg.published_s
    if isinstance(msg, FaultsApplied):
        return msg.applied_at_s
    t = getattr(msg, "t_s", None)
    return float(t) if isinstance(t, int | float) else None


def _salvage(path: Path) -> tuple[list[Any], RecordingMeta | None, str | None]:
    """Every whole record of a (possibly unfinished) recording in file order: (records, meta, why it stopped)."""
    from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    out: list[Any] = []
    meta: RecordingMeta | None = None
    stopped = None
    with path.open("rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise RecordingError(f"{path} is not an MCAP recording")
        f.seek(0)
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Metadata) and rec.name == _META:
                    meta = RecordingMeta.from_metadata(rec.metadata)
                elif isinstance(rec, Schema | Channel | Message | Attachment):
                    out.append(rec)
                elif isinstance(rec, Footer):
                    break
        except RecordingError:
            raise
        except Exception as exc:  # a torn chunk or record: keep what came before it
            stopped = f"{type(exc).__name__} after {sum(isinstance(r, Message) for r in out)} messages"
    return out, meta, stopped


# ----------------------------------------------------------------------------------------- writing


class RecordingWriter:
    """Writes a recording (see the module docstring).

    Args:
        path: The file. If it exists it must be a recording of the same mission, which is continued.
        meta: The mission.
        config_text: The config file, attached as ``mission.toml`` (None: not attached).
        flush_s: Longest wall time a message stays in memory before its chunk is written.

    Raises:
        RecordingError: ``path`` exists and is not a recording of this mission.
    """

    def __init__(self, path: Path, meta: RecordingMeta, *, config_text: str | None = None,
                 flush_s: float = 2.0) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = path
        self.meta = meta
        old: list[Any] = []
        if path.exists() and path.stat().st_size > 0:
            old, old_meta, stopped = _salvage(path)
            same = old_meta is not None and old_meta.mission_id == meta.mission_id and \
                abs(old_meta.epoch_wall_s - meta.epoch_wall_s) <= 1e-3
            if not same:
                raise RecordingError(f"{path} exists and is not a recording of this mission; choose another file")
            _log.info("continuing %s (%s)", path, stopped or "finished")
        self._tmp = path.with_name(path.name + ".new")
        self._file = self._tmp.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=512 * 1024)
        self._writer.start(library="seabed-fleet recorder")
        self._writer.add_metadata(_META, meta.as_metadata())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.continued = self._copy(old)
        if config_text is not None and not self.continued:
            self._writer.add_attachment(create_time=time.time_ns(), log_time=0, name="mission.toml",
                                        media_type="application/toml", data=config_text.encode())
        self._writer.flush()
        self._file.flush()
        os.replace(self._tmp, path)  # the open file follows: from here on the recording is `path`
        self._flush_s = flush_s
        self._last_flush = time.monotonic()

    def _copy(self, records: list[Any]) -> int:
        """The whole messages of an earlier run of this recording, in order; how many."""
        from mcap.records import Attachment, Channel, Message, Schema

        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        n = 0
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Attachment):
                self._writer.add_attachment(create_time=rec.create_time, log_time=rec.log_time, name=rec.name,
                                            media_type=rec.media_type, data=rec.data)
            elif isinstance(rec, Message) and rec.channel_id in channels:
                ch = channels[rec.channel_id]
                sc = schemas.get(ch.schema_id)
                if sc is None:
                    continue
                cid = self._channel(ch.topic, sc.name, sc.data)
                self._writer.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time)
                n += 1
        return n

    def _channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema", schema_data)
            cid = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        return cid

    def _write(self, topic: str, schema_name: str, schema_dict: Mapping[str, Any] | None, body: Any,
               log_time_ns: int, wall_ns: int) -> None:
        if topic not in self._channels:
            data = json.dumps(schema_dict if schema_dict is not None else foxglove.schema(schema_name[9:])).encode()
            self._channel(topic, schema_name, data)
        self._writer.add_message(self._channels[topic], log_time=max(0, log_time_ns), publish_time=wall_ns,
                                 data=json.dumps(body, separators=(",", ":")).encode())
        self.counts[topic] += 1

    def log_time_ns(self, t_s: float | None, wall_ns: int) -> int:
        """The log time of a message about mission time ``t_s`` (its wall time when it has none)."""
        if t_s is None:
            return wall_ns
        return round((self.meta.epoch_wall_s + t_s) * 1e9)

    def add(self, key: str, msg: Message, *, wall_ns: int | None = None) -> None:
        """One message heard on ``key``: its own channel, and the Foxglove views of it."""
        wall = time.time_ns() if wall_ns is None else wall_ns
        t = self.log_time_ns(mission_t_s(msg), wall)
        cls = type(msg)
        self._write("/" + key, f"fleet.{cls.__name__}", json_schema(cls), to_json(msg), t, wall)
        self._foxglove(msg, t, wall)
        self.flush_if_due()

    def _foxglove(self, msg: Message, t: int, wall: int) -> None:
        fx = foxglove
        if isinstance(msg, MapImage):
            self._write(f"/{msg.vehicle}/coverage", "foxglove.Grid", None, fx.grid(msg, t), t, wall)
        elif isinstance(msg, PoseGraph):
            self._write(f"/{msg.vehicle}/trajectory", "foxglove.PosesInFrame", None, fx.poses(msg, t), t, wall)
            self._write(f"/{msg.vehicle}/pose_graph", "foxglove.SceneUpdate", None, fx.pose_graph_scene(msg, t), t, wall)
        elif isinstance(msg, Plan):
            self._write(f"/{msg.vehicle}/plan", "foxglove.SceneUpdate", None, fx.plan_scene(msg, t), t, wall)
        elif isinstance(msg, Status):
            self._write(f"/{msg.vehicle}/estimate", "foxglove.PoseInFrame", None, fx.status_pose(msg, t), t, wall)
        elif isinstance(msg, Truth):
            self._write(f"/{msg.vehicle}/truth", "foxglove.PoseInFrame", None, fx.truth_pose(msg, t), t, wall)
        elif isinstance(msg, PacketEvent):
            self._write("/acoustic/log", "foxglove.Log", None, fx.packet_log(msg, t), t, wall)
        elif isinstance(msg, FaultsApplied):
            self._write("/fleet/log", "foxglove.Log", None, fx.faults_log(msg, t), t, wall)

    def note(self, text: str, *, t_s: float | None = None, warning: bool = False) -> None:
        """A line on ``/fleet/log`` (a process joined or left)."""
        wall = time.time_ns()
        t = self.log_time_ns(t_s, wall)
        self._write("/fleet/log", "foxglove.Log", None, foxglove.log(text, t, name="fleet", warning=warning), t, wall)
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush when ``flush_s`` has passed since the last flush."""
        if time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the open chunk and hand it to the operating system."""
        self._writer.flush()
        self._file.flush()
        self._last_flush = time.monotonic()

    @property
    def messages(self) -> int:
        return sum(self.counts.values()) + self.continued

    def close(self) -> None:
        """Finish the file (its index and summary); idempotent."""
        if self._file.closed:
            return
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()


# ----------------------------------------------------------------------------------------- reading


@dataclass
class RecordingReader:
    """Reads the fleet's messages back from a recording (its per-key channels), in log time order.

    Attributes:
        path: The file.
        meta: The mission (None: a recording without the fleet's metadata, as another tool might write).
        config_text: The mission config it carries (``mission.toml``), or None.
        notes: What was dropped (an unfinished file's torn tail).
        rejected: Messages that did not decode, by reason (counted, never fatal).
    """

    path: Path
    meta: RecordingMeta | None = None
    config_text: str | None = None
    notes: list[str] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    _items: list[tuple[int, str, bytes, str]] = field(default_factory=list)  # (log time, key, JSON, schema)

    @classmethod
    def open(cls, path: str | Path) -> RecordingReader:
        """Read a recording (finished or not).

        Raises:
            RecordingError: Not a file, or not an MCAP file (one line).
        """
        from mcap.records import Attachment, Channel, Message, Schema

        p = Path(path)
        if not p.is_file():
            raise RecordingError(f"{p} is not a file")
        records, meta, stopped = _salvage(p)
        r = cls(p, meta)
        if stopped is not None:
            r.notes.append(f"{p.name} was not finished (its recorder stopped abruptly): {stopped}; read up to there")
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Attachment) and rec.name == "mission.toml":
                r.config_text = bytes(rec.data).decode(errors="replace")
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                sc = schemas.get(ch.schema_id) if ch is not None else None
                if ch is None or sc is None:
                    r.rejected["no_channel"] += 1
                elif sc.name in _BY_TITLE and ch.topic.startswith("/fleet/") and ch.message_encoding == "json":
                    r._items.append((rec.log_time, ch.topic[1:], bytes(rec.data), sc.name))
        r._items.sort(key=lambda it: it[0])
        return r

    def __len__(self) -> int:
        return len(self._items)

    def time_range_ns(self) -> tuple[int, int]:
        if not self._items:
            return 0, 0
        return self._items[0][0], self._items[-1][0]

    @property
    def overrides(self) -> tuple[str, ...]:
        return self.meta.overrides if self.meta is not None else ()

    def mission_t_s(self, log_time_ns: int) -> float:
        """The mission time of a log time."""
        epoch = self.meta.epoch_wall_s if self.meta is not None else 0.0
        return log_time_ns / 1e9 - epoch

    def index_at(self, log_time_ns: int) -> int:
        """The index of the first message at or after ``log_time_ns``."""
        import bisect

        return bisect.bisect_left([it[0] for it in self._items], log_time_ns)

    def messages(self, start: int = 0) -> Iterator[tuple[int, str, Message]]:
        """``(log time ns, key, message)`` from index ``start`` on; undecodable ones are counted and skipped."""
        from fleet.wire.codec import MessageDecodeError

        for t, key, data, schema_name in self._items[start:]:
            try:
                msg: Message = from_json(json.loads(data), _BY_TITLE[schema_name])
            except (MessageDecodeError, ValueError) as exc:
                self.rejected[getattr(exc, "reason", "json")] += 1
                continue
            yield t, key, msg
