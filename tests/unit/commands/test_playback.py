"""Playback of a recording onto a bus: in order, at the chosen speed, paused, and seeking both ways (no sockets)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from commands.playback import Playback, recording_config
from fleet.keys import FleetKeys
from fleet.recording import RecordingMeta, RecordingReader, RecordingWriter
from fleet.transport.memory import InMemoryBus
from fleet.wire.codec import decode
from fleet.wire.messages import Status
from tests.conftest import REPO

KEYS = FleetKeys("play")
META = RecordingMeta(mission="m", mission_id="m-1", fleet_id="play", epoch_wall_s=1000.0, time_scale=10.0,
                     vehicles=("auv1",), overrides=("mission.seed=4",))


def _status(t: float) -> Status:
    return Status(vehicle="auv1", t_s=t, mode="leg", east_m=t, north_m=0.0, heading_rad=0.0)


def _recording(tmp_path: Path, n: int = 50) -> RecordingReader:
    path = tmp_path / "r.mcap"
    w = RecordingWriter(path, META, config_text=(REPO / "configs" / "single_auv.toml").read_text())
    for i in range(n):
        w.add(KEYS.telemetry("auv1", "status"), _status(10.0 * i))
    w.close()
    return RecordingReader.open(path)


class _Heard:
    def __init__(self) -> None:
        self.lock = threading.Lock()  # guards t
        self.t: list[float] = []

    def on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.t.append(decode(payload, Status).t_s)

    def snapshot(self) -> list[float]:
        with self.lock:
            return list(self.t)


def _wait(pred, timeout_s: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return bool(pred())


def test_messages_come_in_order_at_the_speed_asked(tmp_path: Path) -> None:
    reader = _recording(tmp_path, 20)
    bus = InMemoryBus()
    heard = _Heard()
    bus.transport("dash").subscribe(KEYS.all_telemetry, heard.on)
    t0 = time.monotonic()
    with Playback(reader, bus.transport("p"), speed=400.0) as p:  # 190 mission s in about 0.5 wall s
        assert _wait(lambda: p.finished)
    wall = time.monotonic() - t0
    assert heard.snapshot() == [10.0 * i for i in range(20)]
    assert wall >= 0.3  # paced, not all at once (190 s / 400x = 0.48 s)


def test_pause_stops_and_seeking_back_starts_the_receiver_over(tmp_path: Path) -> None:
    reader = _recording(tmp_path, 50)
    bus = InMemoryBus()
    heard = _Heard()
    bus.transport("dash").subscribe(KEYS.all_telemetry, heard.on)
    resets: list[int] = []

    def reset() -> None:
        resets.append(len(heard.snapshot()))
        with heard.lock:
            heard.t.clear()

    with Playback(reader, bus.transport("p"), speed=100.0, reset=reset) as p:
        assert _wait(lambda: len(heard.snapshot()) >= 5)
        p.pause()
        time.sleep(0.1)
        n = len(heard.snapshot())
        time.sleep(0.3)
        assert len(heard.snapshot()) == n and not p.playing
        p.seek(400.0)  # forward: everything up to 400 s at once, then paused there
        assert _wait(lambda: heard.snapshot()[-1:] == [400.0])
        assert heard.snapshot() == [10.0 * i for i in range(41)]
        p.seek(100.0)  # back: the receiver starts over, then gets everything up to 100 s
        assert _wait(lambda: resets and heard.snapshot()[-1:] == [100.0])
        assert heard.snapshot() == [10.0 * i for i in range(11)]
        p.set_speed(1000.0)
        p.play()
        assert _wait(lambda: p.finished)
    assert heard.snapshot() == [10.0 * i for i in range(50)]


def test_the_config_comes_from_the_recording_with_its_overrides(tmp_path: Path) -> None:
    reader = _recording(tmp_path, 2)
    cfg = recording_config(reader, None, ["runtime.time_scale=20.0"])
    assert cfg.mission.seed == 4 and cfg.runtime.time_scale == 20.0 and list(cfg.vehicles) == ["auv1"]
