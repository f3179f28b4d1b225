"""``fleet record --config X --out mission.mcap``: the fleet's bus, recorded into an MCAP file for Foxglove.

A shoreside peer (region ``shore-recorder``; it opens at once and keeps retrying while the router is down)
that subscribes to the agents' telemetry (map, pose graph, plan, status), the simulator's truth and
keyframes, the setpoints, the emulator's acoustic events and the faults it applied, and the processes
joining and leaving, and writes them with :class:`~fleet.recording.RecordingWriter` (one channel per key,
plus Foxglove's well-known messages: see :mod:`fleet.recording`). It runs until SIGINT or SIGTERM (``fleet
up --record FILE`` starts it with the fleet and stops it after the mission), then finishes the file and
prints one line. Started again on its own file (a crash, ``fleet up``'s restart) it continues it.

Concurrency: Zenoh callbacks only push ``(key, payload, wall time)`` onto a bounded queue (an overflow is
counted); the owner thread (:meth:`Recorder.run`'s caller) decodes and writes.
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fleet import process_kit
from fleet.clock import ScaledClock
from fleet.config import Config
from fleet.identities import RECORDER
from fleet.journal import mission_id
from fleet.keys import FleetKeys
from fleet.recording import RecordingMeta, RecordingWriter
from fleet.rejections import RejectionCounter
from fleet.transport.port import Handle, Transport
from fleet.wire.codec import MessageDecoder

__all__ = ["Recorder", "main"]


class Recorder:
    """Records a fleet's bus into a :class:`RecordingWriter` (see the module docstring).

    Args:
        transport: The recorder's session (not closed here).
        keys: The fleet's key expressions.
        writer: Where to write (closed by the caller).
        clock: The mission clock (joins and leaves are stamped with it).
        queue_size: Capacity of the inbound queue.
    """

    def __init__(self, transport: Transport, keys: FleetKeys, writer: RecordingWriter, clock: ScaledClock, *,
                 queue_size: int = 65536) -> None:
        self._transport = transport
        self._keys = keys
        self.writer = writer
        self._clock = clock
        self._inbox: queue.Queue[tuple[str, bytes | None, int]] = queue.Queue(maxsize=queue_size)
        self._handles: list[Handle] = []
        self.rejections = RejectionCounter("recorder", strict=False)
        self._decoder = MessageDecoder("recorder", rejections=self.rejections)
        self.stats: Counter[str] = Counter()
        self._overflow = 0  # written by callback threads only

    def start(self) -> Recorder:
        k, t = self._keys, self._transport
        for expr in (k.all_telemetry, k.emulator_events, k.faults_applied, k.all_truth, k.all_sim_frames,
                     k.all_setpoints):
            self._handles.append(t.subscribe(expr, self._on_message))
        self._handles.append(t.liveliness_subscribe(k.all_alive, lambda key: self._push(key, b"joined"),
                                                    lambda key: self._push(key, b"left")))
        self._handles.append(t.declare_liveliness(k.alive("recorder", "recorder")))
        return self

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles.clear()

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _push(self, key: str, payload: bytes | None) -> None:
        try:
            self._inbox.put_nowait((key, payload, time.time_ns()))
        except queue.Full:
            self._overflow += 1

    def _on_message(self, key: str, payload: bytes) -> None:
        self._push(key, payload)

    def drain(self, timeout_s: float = 0.2) -> int:
        """Write everything heard so far (waiting at most ``timeout_s`` for the first); how many."""
        n = 0
        try:
            item = self._inbox.get(timeout=timeout_s)
        except queue.Empty:
            self.writer.flush_if_due()
            return 0
        while True:
            self._write(*item)
            n += 1
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return n

    def _write(self, key: str, payload: bytes | None, wall_ns: int) -> None:
        if payload in (b"joined", b"left") and "/alive/" in key:
            who = key.split("/alive/", 1)[1].replace("/", " ", 1)
            self.writer.note(f"{who} {payload.decode()}", t_s=self._clock.now_s(), warning=payload == b"left")
            self.stats["liveliness"] += 1
            return
        assert payload is not None
        msg = self._decoder.decode(payload)
        if msg is None:
            return
        self.writer.add(key, msg, wall_ns=wall_ns)
        self.stats["messages"] += 1

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.drain(0.2)
        self.drain(0.0)

    def summary(self) -> dict[str, Any]:
        return {"messages": self.writer.messages, "channels": len(self.writer.counts),
                "rejected": self.rejections.as_dict(), "queue_overflow": self._overflow, **self.stats}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet record",
                                description="Record the fleet's bus into an MCAP file (opens in Foxglove).")
    process_kit.add_common_args(p)
    p.set_defaults(out=None)
    p.add_argument("--flush-s", type=float, default=2.0, help="longest wall time before buffered messages are "
                   "written to the file (default 2)")
    return p


def _meta(cfg: Config, clock: ScaledClock, overrides: Sequence[str]) -> RecordingMeta:
    return RecordingMeta(mission=cfg.mission.name, mission_id=mission_id(cfg), fleet_id=cfg.runtime.fleet_id,
                         epoch_wall_s=clock.epoch_wall_s, time_scale=clock.scale, vehicles=tuple(cfg.vehicles),
                         overrides=tuple(overrides))


def main(argv: Sequence[str] | None = None) -> int:
    from fleet.errors import ConfigError
    from fleet.transport.zenoh_config import shore_config
    from fleet.transport.zenoh_transport import ZenohTransport

    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    cfg = process_kit.config_from_args(args)
    if not args.out:
        raise ConfigError("no output file: give --out mission.mcap")
    out = Path(args.out)
    out.resolve().parent.mkdir(parents=True, exist_ok=True)
    if not 0.1 <= args.flush_s <= 600:
        raise ConfigError(f"--flush-s must be in [0.1, 600] s, got {args.flush_s}")
    keys = FleetKeys(cfg.runtime.fleet_id)
    ep = process_kit.router_endpoint(cfg, args.router)
    epoch = process_kit.parse_epoch(args.epoch)
    credentials = process_kit.credentials_for(cfg, args.credentials, RECORDER)
    with process_kit.StopOnSignal() as sig, ZenohTransport(
        shore_config(router=ep, name="recorder", shared_memory=cfg.runtime.shared_memory, credentials=credentials,
                     lease_ms=cfg.runtime.link_lease_ms),
        name="recorder",
    ) as transport:
        if epoch is None:
            process_kit.say(f"recorder: waiting for the mission clock from the emulator at {ep}")
            clock = process_kit.fetch_clock(transport, keys, sig.event)
            if clock is None:
                return 130
        else:
            clock = process_kit.clock_from_epoch(cfg, epoch)
        config_text = Path(args.config).read_text() if Path(args.config).is_file() else None
        writer = RecordingWriter(out, _meta(cfg, clock, args.set or []), config_text=config_text,
                                 flush_s=args.flush_s)
        try:
            how = f"continuing after {writer.continued} messages" if writer.continued else "new file"
            process_kit.say(f"recorder: recording fleet {cfg.runtime.fleet_id} into {out} ({how}), router {ep}")
            with Recorder(transport, keys, writer, clock) as rec:
                rec.run(sig.event)
                s = rec.summary()
        finally:
            writer.close()
    process_kit.say(f"recorder: {s['messages']} messages on {s['channels']} channels in {out}"
                    + (f", {sum(s['rejected'].values())} undecodable ones skipped" if s["rejected"] else ""))
    return 0
