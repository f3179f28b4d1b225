"""The append-only journal of one process's inputs, in MCAP, and the checkpoints that shorten its replay.

A process whose state is a function of its inputs (a vehicle agent's core; the simulator) appends every
input to its journal as it arrives and, when it starts again after a crash, replays the journal to the
same state. One folder per process (``OUT/journal/agent-auv1/``)::

    segment-0000.mcap     the records of the first run
    segment-0001.mcap     the records of the run that resumed after it (its sequence numbers continue)
    checkpoint.mcap       the newest checkpoint: the state after the first ``seq`` records (optional)
    lock                  held (``flock``) by the process writing the journal

**Segments** are MCAP files written without chunks, so each record is on the disk the moment it is
committed: :meth:`JournalWriter.commit` flushes to the operating system (a ``kill -9`` loses nothing
committed) and a thread of its own fsyncs it every ``fsync_interval_s`` (a power cut loses at most that much;
a slow disk never stalls the process).
Each segment starts with a metadata record ``fleet.journal`` (:class:`JournalIdentity`: format, kind,
name, mission, and the segment's epoch and first sequence number); each record is one MCAP message on
channel ``/journal/<kind>``, JSON with a JSON Schema (so a journal opens in Foxglove like a recording),
its MCAP ``sequence`` the record's number. A process killed while writing leaves a segment without a
footer and possibly a torn last record: reading stops at the first record that is cut short (or whose
JSON does not parse, or whose number is out of order), keeps everything before it and notes where it
stopped (:attr:`JournalContents.notes`). Nothing ever rewrites a segment.

**Checkpoints** are an accelerator, never the only copy: a file with one metadata record (identity,
``seq``, the code's fingerprint) and one attachment (the state, opaque bytes), written to a temporary
name, fsynced and renamed over the last one. A checkpoint of other code, or one that does not read
back, is ignored (the journal replays from its start instead).

**Refusals.** A folder whose segments belong to another mission, another process, an incompatible
format, or that holds something other than a journal is refused with one line
(:class:`JournalError`); nothing in it is changed. :meth:`Journal.set_aside` renames it out of the way
(``fleet agent --fresh``), so data already gathered is never lost.

Concurrency: a :class:`Journal` and its writer belong to one thread (the process's owner thread); the
lock file keeps a second process off the same folder.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import io
import json
import logging
import os
import re
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

from fleet.config import Config, JournalConfig, RuntimeConfig
from fleet.errors import FleetError

__all__ = [
    "JOURNAL_FORMAT",
    "Fsyncer",
    "Journal",
    "JournalContents",
    "JournalError",
    "JournalIdentity",
    "JournalRecord",
    "JournalWriter",
    "code_fingerprint",
    "dump_state",
    "load_state",
    "mission_id",
    "open_journal",
]

_log = logging.getLogger(__name__)

JOURNAL_FORMAT: Final = 1
"""The journal's format version: records of another version are refused, not guessed at."""

_META: Final = "fleet.journal"
_CHECKPOINT_META: Final = "fleet.checkpoint"
_SEGMENT: Final = re.compile(r"^segment-(\d{4,})\.mcap$")
_MAGIC: Final = b"\x89MCAP0\r\n"
_LIBRARY: Final = "seabed-fleet journal"


class JournalError(FleetError):
    """A journal cannot be used (another mission or process, another format, not a journal, in use)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class JournalIdentity:
    """Whose journal a folder is.

    Attributes:
        kind: The process kind (``agent``, ``sim``, ``emulator``).
        name: Which one (the vehicle's name for an agent).
        mission: The mission's fingerprint (:func:`mission_id`).
        format: :data:`JOURNAL_FORMAT`.
    """

    kind: str
    name: str
    mission: str
    format: int = JOURNAL_FORMAT

    @property
    def label(self) -> str:
        return f"{self.kind} {self.name}"

    def problem(self, other: Mapping[str, str]) -> str | None:
        """Why a segment's metadata ``other`` is not of this identity (None: it is)."""
        if other.get("format") != str(self.format):
            return f"format {other.get('format')!r}, not {self.format} (written by another version)"
        if (other.get("kind"), other.get("name")) != (self.kind, self.name):
            return f"the journal of {other.get('kind')} {other.get('name')}, not of {self.label}"
        if other.get("mission") != self.mission:
            return f"of mission {other.get('mission')}, not of this one ({self.mission})"
        return None


def mission_id(cfg: Config) -> str:
    """A fingerprint of everything that decides a mission's course: the config without its ``[runtime]`` and
    ``[journal]`` sections (ports, rates, the time scale and fsyncs may change between runs; the fleet id
    may not)."""
    runtime = RuntimeConfig(fleet_id=cfg.runtime.fleet_id)
    text = repr(dataclasses.replace(cfg, runtime=runtime, journal=JournalConfig(), base_dir=""))
    return f"{cfg.mission.name}-{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def code_fingerprint(*packages: str) -> str:
    """A fingerprint of the source of ``packages`` (a checkpoint of other code is not unpickled)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for pkg in sorted(packages):
        for p in sorted((root / pkg).rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _config_refs(cfg: Config, extra: Mapping[str, Any]) -> dict[str, Any]:
    """The shared, read-only objects a checkpoint refers to instead of copying them: the config, its
    sections and vehicles, and ``extra`` (a reading model, a sensor curve)."""
    refs: dict[str, Any] = {"cfg": cfg, "cfg.vehicles": cfg.vehicles, **extra}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            refs[f"cfg.{f.name}"] = value
    for name, v in cfg.vehicles.items():
        refs[f"vehicle:{name}"] = v
        refs[f"mavlink:{name}"] = v.mavlink
    return refs


def _weak_set(items: list[Any]) -> weakref.WeakSet[Any]:
    return weakref.WeakSet(items)


def dump_state(obj: Any, cfg: Config, extra_refs: Mapping[str, Any] | None = None) -> bytes:
    """``obj`` pickled (the config and ``extra_refs`` by reference) and compressed: a checkpoint's state.

    A ``weakref.WeakSet`` (the coverage map keeps its live snapshots in one) is written as the objects it
    holds at that moment and read back as a weak set of them: they are alive after reading exactly when
    something else in the state holds them, as before.
    """
    import pickle

    import zstandard

    ids = {id(v): k for k, v in _config_refs(cfg, extra_refs or {}).items()}

    class _Pickler(pickle.Pickler):
        def persistent_id(self, o: Any) -> str | None:
            return ids.get(id(o))

        def reducer_override(self, o: Any) -> Any:
            if isinstance(o, weakref.WeakSet):
                return _weak_set, (list(o),)
            return NotImplemented

    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return bytes(zstandard.ZstdCompressor(level=1).compress(buf.getvalue()))


def load_state(data: bytes, cfg: Config, extra_refs: Mapping[str, Any] | None = None) -> Any:
    """What :func:`dump_state` wrote, its references bound to this process's ``cfg`` and ``extra_refs``.

    Raises:
        Exception: Whatever unpickling raises (the caller replays the journal without the checkpoint).
    """
    import pickle

    import zstandard

    refs = _config_refs(cfg, extra_refs or {})

    class _Unpickler(pickle.Unpickler):
        def persistent_load(self, pid: Any) -> Any:
            return refs[pid]

    return _Unpickler(io.BytesIO(zstandard.ZstdDecompressor().decompress(data))).load()


@dataclass(frozen=True, slots=True)
class JournalRecord:
    """One input: its sequence number, kind (``frame``, ``arrival``...) and JSON body."""

    seq: int
    kind: str
    body: Mapping[str, Any]
    log_time_ns: int = 0


@dataclass(frozen=True, kw_only=True)
class JournalContents:
    """What :meth:`Journal.read` found.

    Attributes:
        records: The records after the checkpoint (all of them without one), in order.
        checkpoint: The checkpoint's state (None: none usable).
        checkpoint_seq: How many records the checkpoint covers (0 without one).
        total: Records in the journal.
        segments: Segment files read.
        epoch_wall_s: The mission epoch the journal was written on (None: none was known).
        notes: One line per thing worth saying (a torn last record dropped, a checkpoint ignored).
    """

    records: list[JournalRecord]
    checkpoint: bytes | None = None
    checkpoint_seq: int = 0
    total: int = 0
    segments: int = 0
    epoch_wall_s: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return self.total == 0 and self.checkpoint is None


# ----------------------------------------------------------------------------------------- reading


@dataclass
class _Segment:
    path: Path
    meta: dict[str, str] | None = None
    records: list[JournalRecord] = field(default_factory=list)
    stopped: str | None = None  # why reading stopped before the footer


def _stream_records(f: IO[bytes]) -> Iterator[Any]:
    from mcap.stream_reader import StreamReader

    yield from StreamReader(f, validate_crcs=True).records


def _read_segment(path: Path, first_seq: int) -> _Segment:
    """Every whole record of one segment; raises JournalError for a file that is not an MCAP at all."""
    from mcap.records import Channel, Footer, Message, Metadata

    seg = _Segment(path)
    channels: dict[int, str] = {}
    with path.open("rb") as f:
        head = f.read(len(_MAGIC))
        if head != _MAGIC[: len(head)]:
            raise JournalError(f"{path} is not a journal (not an MCAP file)")
        if len(head) < len(_MAGIC):
            seg.stopped = "cut inside its header"
            return seg
        f.seek(0)
        seq = first_seq
        try:
            for rec in _stream_records(f):
                if isinstance(rec, Metadata) and rec.name == _META and seg.meta is None:
                    seg.meta = dict(rec.metadata)
                    seq = int(seg.meta.get("first_seq", first_seq))
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec.topic.rsplit("/", 1)[-1]
                elif isinstance(rec, Message):
                    if rec.sequence != seq or rec.channel_id not in channels:
                        seg.stopped = f"record {rec.sequence} out of order (expected {seq})"
                        break
                    body = json.loads(rec.data)
                    seg.records.append(JournalRecord(seq, channels[rec.channel_id], body, rec.log_time))
                    seq += 1
                elif isinstance(rec, Footer):
                    break
        except Exception as exc:  # a torn record: every whole record before it is kept
            seg.stopped = f"a torn record dropped after {len(seg.records)} whole ones ({type(exc).__name__})"
    return seg


def _read_checkpoint(path: Path, identity: JournalIdentity, code: str) -> tuple[int, bytes | None, str | None]:
    """(seq, state, note) of a checkpoint file; state None (with the reason) when it cannot be used."""
    from mcap.records import Attachment, Metadata

    meta: dict[str, str] | None = None
    data: bytes | None = None
    try:
        with path.open("rb") as f:
            for rec in _stream_records(f):
                if isinstance(rec, Metadata) and rec.name == _CHECKPOINT_META:
                    meta = dict(rec.metadata)
                elif isinstance(rec, Attachment) and rec.name == "state":
                    data = bytes(rec.data)
    except Exception as exc:
        return 0, None, f"checkpoint {path.name} unreadable ({type(exc).__name__}); replaying from the start"
    if meta is None or data is None:
        return 0, None, f"checkpoint {path.name} incomplete; replaying from the start"
    problem = identity.problem(meta)
    if problem is not None:
        return 0, None, f"checkpoint {path.name} is {problem}; replaying from the start"
    if meta.get("code") != code:
        return 0, None, f"checkpoint {path.name} was made by other code; replaying the journal from the start"
    return int(meta["seq"]), data, None


# ----------------------------------------------------------------------------------------- writing


class Fsyncer:
    """fsyncs a file every ``interval_s`` from a thread of its own, so that a slow disk never stalls the
    owner thread that writes it (the owner only hands its writes to the operating system, which already
    survives a killed process; the fsync is for a power cut).

    Concurrency: the thread only calls ``os.fsync`` on a file descriptor (of ``fd``, or of ``path`` opened
    read-only, whichever inode it names at that moment); :meth:`close` stops it before the file closes.
    """

    def __init__(self, interval_s: float, *, fd: int | None = None, path: Path | None = None) -> None:
        self._fd, self._path = fd, path
        self._interval_s = interval_s
        self._stop = threading.Event()
        self.fsyncs = 0
        self._thread: threading.Thread | None = None
        if interval_s > 0:
            self._thread = threading.Thread(target=self._run, name="journal-fsync", daemon=True)
            self._thread.start()

    def _once(self) -> None:
        try:
            if self._fd is not None:
                os.fsync(self._fd)
            elif self._path is not None and self._path.exists():
                fd = os.open(self._path, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            self.fsyncs += 1
        except OSError as exc:  # a file replaced under us, or a disk error: the next round tries again
            _log.debug("fsync failed: %s", exc)

    def _run(self) -> None:
        while not self._stop.wait(self._interval_s):
            self._once()

    def close(self) -> None:
        """Stop the thread and fsync once more."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        self._once()


class JournalWriter:
    """Appends records to one segment; see the module docstring for what is durable when.

    Args:
        path: The segment file (created).
        identity: Whose journal this is.
        first_seq: The sequence number of this segment's first record.
        epoch_wall_s: The mission epoch (None: unknown).
        schemas: JSON Schema per record kind (every kind written must have one).
        fsync_interval_s: Longest wall time between two fsyncs of committed records.
    """

    def __init__(
        self,
        path: Path,
        identity: JournalIdentity,
        *,
        first_seq: int,
        epoch_wall_s: float | None,
        schemas: Mapping[str, Mapping[str, Any]],
        fsync_interval_s: float = 1.0,
    ) -> None:
        from mcap.writer import Writer

        self.path = path
        self._file = path.open("xb")
        self._writer = Writer(self._file, use_chunking=False, use_summary_offsets=False)
        self._writer.start(library=_LIBRARY)
        meta = {"format": str(identity.format), "kind": identity.kind, "name": identity.name,
                "mission": identity.mission, "first_seq": str(first_seq),
                "epoch_wall_s": "" if epoch_wall_s is None else repr(epoch_wall_s)}
        self._writer.add_metadata(_META, meta)
        self._channels: dict[str, int] = {}
        for kind, schema in schemas.items():
            sid = self._writer.register_schema(f"fleet.journal.{kind}", "jsonschema", json.dumps(schema).encode())
            self._channels[kind] = self._writer.register_channel(f"/journal/{kind}", "json", sid)
        self.seq = first_seq
        self.bytes_written = 0
        self._dirty = False
        self.commit(force_fsync=True)
        self._fsyncer = Fsyncer(fsync_interval_s, fd=self._file.fileno()) if fsync_interval_s > 0 else None

    def append(self, kind: str, body: Mapping[str, Any], *, log_time_ns: int = 0) -> int:
        """Append one record (not yet committed); its sequence number."""
        data = json.dumps(body, separators=(",", ":")).encode()
        self._writer.add_message(self._channels[kind], log_time=max(0, log_time_ns), data=data,
                                 publish_time=time.time_ns(), sequence=self.seq)
        self.bytes_written += len(data)
        self.seq += 1
        self._dirty = True
        return self.seq - 1

    def commit(self, *, force_fsync: bool = False) -> None:
        """Hand every appended record to the operating system (the fsync thread makes them durable within
        its interval; ``force_fsync`` here and now, or with no interval: every commit)."""
        if self._dirty or force_fsync:
            self._file.flush()
            self._dirty = False
        if force_fsync or getattr(self, "_fsyncer", None) is None:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """Finish the segment (its summary and footer) and close it; idempotent."""
        if self._file.closed:
            return
        try:
            if self._fsyncer is not None:
                self._fsyncer.close()
            self._writer.finish()
            self.commit(force_fsync=True)
        finally:
            self._file.close()


class Journal:
    """One process's journal folder (see the module docstring).

    Args:
        folder: The folder (created on :meth:`lock`).
        identity: Whose journal it must be.
        code: The code fingerprint a checkpoint must carry (:func:`code_fingerprint`).
    """

    def __init__(self, folder: Path, identity: JournalIdentity, *, code: str = "") -> None:
        self.folder = folder
        self.identity = identity
        self.code = code
        self._lock: IO[bytes] | None = None

    def segments(self) -> list[Path]:
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.iterdir() if _SEGMENT.match(p.name))

    def exists(self) -> bool:
        """Whether the folder holds anything at all (a journal or something in its place)."""
        return self.folder.exists() and (not self.folder.is_dir() or any(
            p.name != "lock" for p in self.folder.iterdir()))

    def lock(self) -> None:
        """Create the folder and take its lock.

        Raises:
            JournalError: It is not a folder, or another process holds the lock.
        """
        if self.folder.exists() and not self.folder.is_dir():
            raise JournalError(f"{self.folder} is not a journal folder (a file is in its place)")
        self.folder.mkdir(parents=True, exist_ok=True)
        f = (self.folder / "lock").open("a+b")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            f.close()
            raise JournalError(f"journal {self.folder} is in use by another process") from exc
        self._lock = f

    def unlock(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def read(self, *, use_checkpoint: bool = True) -> JournalContents:
        """Every whole record (after the newest usable checkpoint), with notes on what was dropped.

        Raises:
            JournalError: The folder is not this identity's journal (one line saying why).
        """
        if self.folder.exists() and not self.folder.is_dir():
            raise JournalError(f"{self.folder} is not a journal folder (a file is in its place)")
        stray = [p.name for p in self.folder.iterdir() if p.name not in ("lock", "checkpoint.mcap")
                 and not _SEGMENT.match(p.name) and not p.name.endswith(".tmp")] if self.folder.is_dir() else []
        if stray:
            raise JournalError(f"{self.folder} holds {', '.join(sorted(stray)[:3])}, which is not part of a journal")
        records: list[JournalRecord] = []
        notes: list[str] = []
        epoch: float | None = None
        paths = self.segments()
        for i, path in enumerate(paths):
            seg = _read_segment(path, len(records))
            if seg.meta is None:
                if i == len(paths) - 1 and not seg.records:  # killed before its first record: nothing lost
                    notes.append(f"{path.name}: empty (its process stopped before writing a record)")
                    continue
                raise JournalError(f"{path} is not a journal (no {_META} record)")
            problem = self.identity.problem(seg.meta)
            if problem is not None:
                raise JournalError(f"{self.folder} is {problem}")
            if int(seg.meta.get("first_seq", -1)) != len(records):
                raise JournalError(f"{path} starts at record {seg.meta.get('first_seq')}, "
                                   f"but the segments before it hold {len(records)}")
            if seg.meta.get("epoch_wall_s"):
                epoch = float(seg.meta["epoch_wall_s"])
            if seg.stopped is not None:
                notes.append(f"{path.name}: {seg.stopped}")
            records.extend(seg.records)
        contents = JournalContents(records=records, total=len(records), segments=len(paths), epoch_wall_s=epoch,
                                   notes=notes)
        return self._with_checkpoint(contents) if use_checkpoint else contents

    def _with_checkpoint(self, contents: JournalContents) -> JournalContents:
        path = self.folder / "checkpoint.mcap"
        if not path.exists():
            return contents
        seq, state, note = _read_checkpoint(path, self.identity, self.code)
        if note is not None:
            contents.notes.append(note)
            return contents
        if seq > contents.total:
            contents.notes.append(f"checkpoint at record {seq} is past the journal's end ({contents.total}); ignored")
            return contents
        return dataclasses.replace(contents, records=contents.records[seq:], checkpoint=state, checkpoint_seq=seq)

    def open_writer(
        self, *, first_seq: int, epoch_wall_s: float | None, schemas: Mapping[str, Mapping[str, Any]],
        fsync_interval_s: float,
    ) -> JournalWriter:
        """A writer for a new segment (after the existing ones)."""
        existing = self.segments()
        index = int(_SEGMENT.match(existing[-1].name).group(1)) + 1 if existing else 0  # type: ignore[union-attr]
        return JournalWriter(self.folder / f"segment-{index:04d}.mcap", self.identity, first_seq=first_seq,
                             epoch_wall_s=epoch_wall_s, schemas=schemas, fsync_interval_s=fsync_interval_s)

    def write_checkpoint(self, seq: int, state: bytes, *, fsync: bool = True) -> int:
        """Replace the checkpoint with ``state`` after ``seq`` records; its size in bytes."""
        from mcap.writer import Writer

        meta = {"format": str(self.identity.format), "kind": self.identity.kind, "name": self.identity.name,
                "mission": self.identity.mission, "seq": str(seq), "code": self.code}
        tmp = self.folder / "checkpoint.mcap.tmp"
        with tmp.open("wb") as f:
            w = Writer(f, use_chunking=False, use_summary_offsets=False)
            w.start(library=_LIBRARY)
            w.add_metadata(_CHECKPOINT_META, meta)
            w.add_attachment(create_time=time.time_ns(), log_time=0, name="state",
                             media_type="application/octet-stream", data=state)
            w.finish()
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        target = self.folder / "checkpoint.mcap"
        os.replace(tmp, target)
        return target.stat().st_size

    def set_aside(self) -> Path | None:
        """Rename the folder (or the file in its place) out of the way; where it went (None: nothing there)."""
        if not self.folder.exists():
            return None
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        target = self.folder.with_name(f"{self.folder.name}.set-aside-{stamp}")
        n = 1
        while target.exists():
            n += 1
            target = self.folder.with_name(f"{self.folder.name}.set-aside-{stamp}-{n}")
        self.folder.rename(target)
        return target



def open_journal(
    cfg: Config, identity: JournalIdentity, folder: Path | None, *, code: str, fresh: bool,
    epoch_wall_s: float | None, say: Callable[[str], None],
) -> tuple[Journal | None, JournalContents | None, float | None]:
    """A process's journal, locked, what it holds (None when empty), and the mission epoch to run on (the
    journal's when none was given); (None, None, epoch) when journals are off or there is nowhere to keep one.

    Raises:
        JournalError: The journal is another mission's or process's, of another format, not a journal, or
            in use; or its epoch is not the one given (one line; ``fresh`` sets it aside first).
    """
    if folder is None or not cfg.journal.enabled:
        why = "journal.enabled is false" if not cfg.journal.enabled else "no --out or --journal"
        say(f"{identity.label}: no journal ({why}): a crash would start it again from the start")
        return None, None, epoch_wall_s
    journal = Journal(folder, identity, code=code)
    if fresh:
        moved = journal.set_aside()
        if moved is not None:
            say(f"{identity.label}: --fresh: the journal is set aside as {moved}; starting anew")
    journal.lock()
    try:
        contents = journal.read()
        if contents.epoch_wall_s is not None and not contents.empty:
            if epoch_wall_s is None:
                epoch_wall_s = contents.epoch_wall_s
            elif abs(epoch_wall_s - contents.epoch_wall_s) > 1e-3:
                raise JournalError(
                    f"journal {folder} is of the mission whose time 0 was {contents.epoch_wall_s!r}, not "
                    f"--epoch {epoch_wall_s!r}; give that epoch, or --fresh to set the journal aside")
    except BaseException:
        journal.unlock()
        raise
    for note in contents.notes:
        say(f"{identity.label}: journal {note}")
    return journal, (None if contents.empty else contents), epoch_wall_s
