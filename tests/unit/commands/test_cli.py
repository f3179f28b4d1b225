"""The ``fleet`` command line: dispatch, global options, exit codes, and what each subcommand needs to start."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from commands.cli import main
from tests.conftest import FIELD_CURVE, REPO


def test_mavsim_subcommand_has_its_own_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["mavsim", "--help"])
    assert exc.value.code == 0
    assert "usage: fleet mavsim" in capsys.readouterr().out


def test_unknown_subcommand_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fly"])
    assert exc.value.code == 2


# ------------------------------------------------------------------------------------ behaviour


ALOG_HEADER = "%% LOGSTART 0\n"


def _alog(path: Path) -> Path:
    """A short north-south pass west and south of the origin, as a MOOS alog."""
    lines = [ALOG_HEADER]
    for i in range(200):
        t = i * 1.0
        lines.append(f"{t:.2f} RTK_X pos -100.0\n{t:.2f} RTK_Y pos {-350.0 + i:.1f}\n")
    path.write_text("".join(lines))
    return path


def _replay(tmp_path: Path, *extra: str) -> list[str]:
    return ["replay", "--alog", str(_alog(tmp_path / "pass.alog")), "--workspace", "-155,-110:45,-110:45,-360:-155,-360",
            "--sensor-curve", str(FIELD_CURVE), *extra]


def test_replay_takes_a_workspace_west_and_south_of_the_origin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    assert main(_replay(tmp_path, "--json", str(out))) == 0
    res = json.loads(out.read_text())
    assert res["cells"] == 200 * 250 and res["fraction_covered"] > 0.05  # one pass of a 200 m x 250 m box


@pytest.mark.parametrize("where", ["before", "after"])
def test_global_options_work_before_or_after_the_subcommand(
    tmp_path: Path, where: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = _replay(tmp_path)
    argv = ["-v", *argv] if where == "before" else [*argv, "-v"]
    assert main(argv) == 0
    assert logging.getLogger().level == logging.INFO
    assert "mean confidence" in capsys.readouterr().out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("fleet ")
    assert main(["replay", "--version"]) == 0  # after the subcommand too


def test_replay_into_a_missing_folder_is_refused_before_the_computation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import commands.replay

    def not_called(*a: object, **k: object) -> None:
        raise AssertionError("the replay ran before the output folder was checked")

    monkeypatch.setattr(commands.replay, "replay_alog", not_called)
    assert main(_replay(tmp_path, "--json", str(tmp_path / "missing" / "r.json"))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --json") and "does not exist" in err


def test_a_bad_config_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Exit 2; a failure at run time exits 1 (``test_faults_without_an_emulator_is_a_one_line_error``)."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission]\nname = 'x'\n")  # no vehicles
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no [vehicles] table" in err


@pytest.mark.parametrize("command", ["run", "replay", "up", "emulator", "agent", "sim", "dashboard", "faults", "mavsim"])
def test_help_of_every_subcommand_needs_neither_gtsam_nor_zenoh(command: str) -> None:
    code = (
        "import sys\nfrom commands.cli import main\n"
        f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit as e:\n    assert e.code == 0, e.code\n"
        "print(sorted(m for m in ('gtsam', 'zenoh') if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert "usage: fleet" in proc.stdout and proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout[-300:]
