"""The journal: what a crash leaves is read back to its last whole record; a foreign journal is refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet.config import load_config
from fleet.journal import Journal, JournalError, JournalIdentity, mission_id
from tests.conftest import REPO

ME = JournalIdentity(kind="agent", name="auv1", mission="m-1")
SCHEMAS = {"frame": {"type": "object"}, "count": {"type": "object"}}


def _write(folder: Path, n: int, *, identity: JournalIdentity = ME, first: int = 0, close: bool = True) -> Path:
    j = Journal(folder, identity)
    j.lock()
    w = j.open_writer(first_seq=first, epoch_wall_s=123.5, schemas=SCHEMAS, fsync_interval_s=0.0)
    for i in range(first, first + n):
        w.append("frame", {"i": i, "x": 0.1 * i}, log_time_ns=i * 10**9)
        w.commit()
    path = w.path
    if close:
        w.close()
    else:  # killed: the file stays without its footer (the OS has what was committed)
        w._file.flush()
    j.unlock()
    return path


def _read(folder: Path, identity: JournalIdentity = ME) -> tuple[list[int], list[str]]:
    c = Journal(folder, identity).read()
    return [int(r.body["i"]) for r in c.records], c.notes


def test_records_read_back_in_order_with_the_epoch(tmp_path: Path) -> None:
    _write(tmp_path / "j", 50)
    c = Journal(tmp_path / "j", ME).read()
    assert [r.seq for r in c.records] == list(range(50)) and c.total == 50 and c.epoch_wall_s == 123.5
    assert c.records[7].body == {"i": 7, "x": 0.1 * 7} and c.records[7].kind == "frame"
    assert c.notes == []


def test_a_killed_writer_loses_nothing_committed(tmp_path: Path) -> None:
    _write(tmp_path / "j", 40, close=False)
    ids, _ = _read(tmp_path / "j")
    assert ids == list(range(40))


def test_a_cut_anywhere_keeps_every_whole_record_before_it_and_never_raises(tmp_path: Path) -> None:
    path = _write(tmp_path / "j", 30, close=False)
    data = path.read_bytes()
    full, _ = _read(tmp_path / "j")
    assert len(full) == 30
    rng = np.random.default_rng(3)
    cuts = sorted(set(rng.integers(0, len(data), 120).tolist()) | set(range(len(data) - 80, len(data))))
    seen_torn = False
    for cut in cuts:
        path.write_bytes(data[:cut])
        ids, notes = _read(tmp_path / "j")
        assert ids == list(range(len(ids))), cut  # a prefix, in order, no partial record
        assert len(ids) <= 30
        seen_torn |= any("torn" in n for n in notes)
    assert seen_torn
    path.write_bytes(data[: len(data) - 5])  # cut inside the last record: exactly one lost
    assert _read(tmp_path / "j")[0] == list(range(29))


def test_a_resumed_run_continues_the_sequence_in_a_new_segment(tmp_path: Path) -> None:
    _write(tmp_path / "j", 10, close=False)
    _write(tmp_path / "j", 5, first=10)
    ids, _ = _read(tmp_path / "j")
    assert ids == list(range(15))
    assert len(Journal(tmp_path / "j", ME).segments()) == 2


@pytest.mark.parametrize(
    ("identity", "words"),
    [
        (JournalIdentity(kind="agent", name="auv2", mission="m-1"), "agent auv2, not of agent auv1"),
        (JournalIdentity(kind="agent", name="auv1", mission="m-2"), "of mission m-2"),
        (JournalIdentity(kind="agent", name="auv1", mission="m-1", format=99), "format '99'"),
    ],
)
def test_a_foreign_journal_is_refused_in_one_line(tmp_path: Path, identity: JournalIdentity, words: str) -> None:
    _write(tmp_path / "j", 3, identity=identity)
    with pytest.raises(JournalError) as err:
        Journal(tmp_path / "j", ME).read()
    assert words in str(err.value) and "\n" not in str(err.value)


def test_something_else_in_its_place_is_refused_and_left_as_it_is(tmp_path: Path) -> None:
    (tmp_path / "j").mkdir()
    seg = tmp_path / "j" / "segment-0000.mcap"
    seg.write_bytes(np.random.default_rng(1).bytes(5000))
    with pytest.raises(JournalError, match="not a journal"):
        Journal(tmp_path / "j", ME).read()
    assert seg.stat().st_size == 5000
    (tmp_path / "f").write_text("hello")
    with pytest.raises(JournalError, match="a file is in its place"):
        Journal(tmp_path / "f", ME).lock()
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "notes.txt").write_text("mine")
    with pytest.raises(JournalError, match="not part of a journal"):
        Journal(tmp_path / "k", ME).read()


def test_a_journal_is_used_by_one_process_at_a_time_and_set_aside_on_request(tmp_path: Path) -> None:
    a = Journal(tmp_path / "j", ME)
    a.lock()
    with pytest.raises(JournalError, match="in use"):
        Journal(tmp_path / "j", ME).lock()
    a.unlock()
    _write(tmp_path / "j", 2)
    moved = Journal(tmp_path / "j", ME).set_aside()
    assert moved is not None and moved.exists() and not (tmp_path / "j").exists()
    assert Journal(tmp_path / "j", ME).read().empty


def test_a_checkpoint_skips_the_records_it_covers_and_other_code_s_is_ignored(tmp_path: Path) -> None:
    _write(tmp_path / "j", 20)
    j = Journal(tmp_path / "j", ME, code="abc")
    j.write_checkpoint(12, b"state after 12")
    c = j.read()
    assert c.checkpoint == b"state after 12" and c.checkpoint_seq == 12
    assert [r.seq for r in c.records] == list(range(12, 20)) and c.total == 20
    other = Journal(tmp_path / "j", ME, code="xyz").read()
    assert other.checkpoint is None and len(other.records) == 20 and "other code" in other.notes[0]
    (tmp_path / "j" / "checkpoint.mcap").write_bytes(b"\x89MCAP0\r\n\x01garbage")
    broken = Journal(tmp_path / "j", ME, code="abc").read()
    assert broken.checkpoint is None and len(broken.records) == 20 and broken.notes


def test_the_mission_id_ignores_the_runtime_and_journal_sections() -> None:
    cfg = load_config(REPO / "configs" / "two_vehicles.toml")
    same = load_config(REPO / "configs" / "two_vehicles.toml", ["runtime.time_scale=40.0", "journal.fsync_interval_s=5.0"])
    other = load_config(REPO / "configs" / "two_vehicles.toml", ["mission.seed=9"])
    assert mission_id(cfg) == mission_id(same) != mission_id(other)
