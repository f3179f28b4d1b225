"""What every process shares: time-stamped output that lines up across the fleet's logs."""

from __future__ import annotations

import logging

import pytest

from fleet import process_kit
from fleet.clock import SimClock


@pytest.fixture(autouse=True)
def _no_log_clock() -> None:
    process_kit.set_log_clock(None)
    yield
    process_kit.set_log_clock(None)


def test_a_line_is_stamped_with_wall_and_mission_time(capsys: pytest.CaptureFixture[str]) -> None:
    process_kit.say("before the clock")
    clock = SimClock()
    clock.advance_to(123.45)
    process_kit.set_log_clock(clock)
    process_kit.say("agent auv1: router connected")
    first, second = capsys.readouterr().out.splitlines()
    assert process_kit.TIME_PREFIX.match(first) and " mission=- before the clock" in first
    assert process_kit.TIME_PREFIX.match(second) and second.endswith(" mission=+123.5s agent auv1: router connected")
    assert process_kit.strip_time_prefix(second) == "agent auv1: router connected"
    assert process_kit.strip_time_prefix("no stamp here") == "no stamp here"


def test_log_records_carry_the_same_stamp(caplog: pytest.LogCaptureFixture) -> None:
    process_kit.setup_logging(False)
    process_kit.setup_logging(True)  # a later call raises the level, never adds a second handler
    root = logging.getLogger()
    stamped = [h for h in root.handlers if isinstance(h.formatter, process_kit._Stamped)]
    assert len(stamped) == 1 and root.level == logging.INFO
    record = logging.LogRecord("fleet.x", logging.WARNING, __file__, 1, "hello %s", ("there",), None)
    text = stamped[0].format(record)
    assert process_kit.TIME_PREFIX.match(text) and text.endswith("WARNING fleet.x: hello there")
    root.removeHandler(stamped[0])
    root.setLevel(logging.WARNING)
