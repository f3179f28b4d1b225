"""The ``fleet`` command line dispatches to its subcommands."""

from __future__ import annotations

import pytest

from commands.cli import main


def test_mavsim_subcommand_has_its_own_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["mavsim", "--help"])
    assert exc.value.code == 0
    assert "usage: fleet mavsim" in capsys.readouterr().out


def test_unknown_subcommand_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fly"])
    assert exc.value.code == 2
