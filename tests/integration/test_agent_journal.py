"""``fleet agent`` and its journal on the command line: a torn journal resumes from its last whole record; a
journal of another vehicle, or a random file in its place, is one clear line and exit status 1, never a
crash and never a silent fresh start; ``--fresh`` sets it aside (nothing is deleted) and starts anew."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from fleet.config import load_config
from fleet.journal import Journal, JournalIdentity, code_fingerprint, mission_id
from tests.conftest import REPO
from tests.integration.fleet_processes import (
    TWO,
    env,
    fleet_argv,
    free_port,
    make_credentials,
    started,
    wait_for,
    with_sets,
)
from tests.unit.vehicle_agent.runtime.test_journaled_core import drive

SETS = ['vehicles.auv1.workspace="50,-60:110,-60:110,-130:50,-130"',
        'vehicles.auv2.workspace="250,-60:310,-60:310,-130:250,-130"', "planner.turn_margin_m=15.0",
        'runtime.fleet_id="journalcli"']


@pytest.fixture(scope="module")
def journals(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Real journals of both vehicles, 60 keyframes each, as the agents write them (the agents' own format);
    auv1's as a killed agent leaves it (committed, no footer)."""
    folder = tmp_path_factory.mktemp("journals")
    cfg = load_config(TWO, SETS)
    cores = drive(cfg, folder, 60)
    for name, jc in cores.items():
        jc.commit()
        if name != "auv1":
            jc.close()
        assert jc.journal is not None
        jc.journal.unlock()
    return folder


def _agent(out: Path, *extra: str, sets: list[str] | None = None) -> list[str]:
    closed = f'runtime.router_listen="tls/127.0.0.1:{free_port()}"'  # nobody listens: the agent waits
    creds = out.parent / f"{out.name}-credentials"
    if not creds.exists():
        make_credentials(creds)
    return fleet_argv("agent", "--config", str(TWO), "--vehicle", "auv1", "--out", str(out), "--credentials", str(creds),
                      *with_sets([*(sets or SETS), closed]), *extra)


def _copy(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True)
    for p in src.iterdir():
        if p.name != "lock":
            (dst / p.name).write_bytes(p.read_bytes())


def _refused(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(_agent(out), capture_output=True, text=True, timeout=60, cwd=REPO, env=env())


def test_a_journal_of_another_vehicle_or_a_random_file_is_one_line_and_nothing_is_touched(
        journals: Path, tmp_path: Path) -> None:
    out = tmp_path / "other"
    _copy(journals / "auv2", out / "journal" / "agent-auv1")
    proc = _refused(out)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("error: ") and "journal of agent auv2, not of agent auv1" in proc.stderr
    out = tmp_path / "random"
    (out / "journal" / "agent-auv1").mkdir(parents=True)
    seg = out / "journal" / "agent-auv1" / "segment-0000.mcap"
    seg.write_bytes(np.random.default_rng(7).bytes(4096))
    proc = _refused(out)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "is not a journal" in proc.stderr, proc.stderr
    assert seg.stat().st_size == 4096
    out = tmp_path / "file"
    (out / "journal").mkdir(parents=True)
    (out / "journal" / "agent-auv1").write_text("not a folder")
    proc = _refused(out)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "a file is in its place" in proc.stderr


def test_a_torn_journal_resumes_from_its_last_whole_record(journals: Path, tmp_path: Path) -> None:
    out = tmp_path / "torn"
    folder = out / "journal" / "agent-auv1"
    _copy(journals / "auv1", folder)
    (folder / "checkpoint.mcap").unlink(missing_ok=True)
    seg = folder / "segment-0000.mcap"
    cfg = load_config(TWO, SETS)
    whole = Journal(folder, JournalIdentity(kind="agent", name="auv1", mission=mission_id(cfg)),
                    code=code_fingerprint("fleet", "vehicle_agent")).read()
    data = seg.read_bytes()
    seg.write_bytes(data[: len(data) - 30])  # inside the last record (a killed agent's journal has no footer)
    log = tmp_path / "agent.log"
    with started(_agent(out), log, env=env()) as agent:
        assert wait_for(lambda: "resumed from its journal" in log.read_text() or agent.poll() is not None, 60.0)
        text = log.read_text()
        assert agent.poll() is None, text
    assert "journal segment-0000.mcap: a torn record dropped after" in text, text
    n = int(text.split("resumed from its journal: ")[1].split(" records")[0])
    assert whole.total - n == 1  # the torn record, nothing else


def test_fresh_sets_the_journal_aside_and_starts_anew(journals: Path, tmp_path: Path) -> None:
    out = tmp_path / "fresh"
    _copy(journals / "auv2", out / "journal" / "agent-auv1")
    log = tmp_path / "agent.log"
    with started(_agent(out, "--fresh"), log, env=env()) as agent:
        assert wait_for(lambda: "waiting for the vehicle" in log.read_text() or agent.poll() is not None, 60.0)
        time.sleep(0.2)
        text = log.read_text()
        assert agent.poll() is None, text
    assert "--fresh: the journal is set aside as" in text and "resumed" not in text
    aside = [p for p in (out / "journal").iterdir() if p.name.startswith("agent-auv1.set-aside-")]
    assert len(aside) == 1 and (aside[0] / "segment-0000.mcap").exists()  # nothing deleted
