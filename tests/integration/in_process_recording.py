"""A recording of an in-process mission, made fast for tests: the runner's vehicles, their telemetry as the
agents build it, the truth, and every copy's fate, written by the recorder's own writer."""

from __future__ import annotations

import time
from pathlib import Path

from fleet.config import Config
from fleet.journal import mission_id
from fleet.keys import FleetKeys
from fleet.recording import RecordingMeta, RecordingWriter
from fleet.wire.messages import PacketEvent, Truth
from simulation.runner import FleetRun
from vehicle_agent.runtime import telemetry

__all__ = ["record_in_process"]


def record_in_process(cfg: Config, path: Path, config_file: Path, overrides: list[str], *, every_s: float = 5.0,
                      until_s: float | None = None) -> int:
    """Run ``cfg`` in process and record it into ``path`` as ``fleet record`` would; the messages written."""
    keys = FleetKeys(cfg.runtime.fleet_id)
    meta = RecordingMeta(mission=cfg.mission.name, mission_id=mission_id(cfg), fleet_id=cfg.runtime.fleet_id,
                         epoch_wall_s=time.time(), time_scale=cfg.runtime.time_scale, vehicles=tuple(cfg.vehicles),
                         overrides=tuple(overrides))
    writer = RecordingWriter(path, meta, config_text=config_file.read_text())
    fleet = FleetRun(cfg)
    channel = fleet.channel
    if channel is not None:
        due = channel.due

        def recorded_due(t_s: float) -> list:  # type: ignore[type-arg]
            events = due(t_s)
            for ev in events:
                writer.add(keys.emulator_events, PacketEvent(
                    kind="rx", packet_id=ev.packet_id, sender=ev.sender, receiver=ev.receiver, fate=ev.fate,
                    reason=ev.reason, send_time_s=ev.send_time_s, due_time_s=ev.due_time_s, published_s=t_s,
                    rate=ev.rate, n_bytes=ev.n_bytes, airtime_s=ev.airtime_s))
            return events

        channel.due = recorded_due  # type: ignore[method-assign]
    next_s = 0.0
    while not fleet.done and (until_s is None or fleet.t_s < until_s):
        fleet.step()
        for r in fleet.runs:
            t = r.sim.truth
            writer.add(keys.truth(r.name), Truth(vehicle=r.name, t_s=t.t_s, east_m=t.east_m, north_m=t.north_m,
                                                 depth_m=t.depth_m, heading_rad=t.yaw_rad))
        if fleet.t_s >= next_s:
            next_s = fleet.t_s + every_s
            for r in fleet.runs:
                for topic, msg in (("map", telemetry.map_image(r.core)), ("graph", telemetry.pose_graph(r.core)),
                                   ("plan", telemetry.plan(r.core)), ("status", telemetry.status(r.core))):
                    writer.add(keys.telemetry(r.name, topic), msg)  # type: ignore[arg-type]
    for r in fleet.runs:  # the end of each survey, as the agents' last status says it
        writer.add(keys.telemetry(r.name, "status"), telemetry.status(r.core, done=True))
    writer.close()
    return writer.messages
