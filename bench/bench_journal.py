"""What the journals cost and what they buy: bytes, CPU, and the time a crashed agent takes to come back.

Measured, on the two-vehicle mission of ``configs/two_vehicles.toml`` with each vehicle's core fed as its
agent feeds it (frame step, its packet through the channel model, arrivals), through
:class:`~vehicle_agent.runtime.journaled_core.JournaledCore`:

* **overhead**: CPU per keyframe with the journal off and on (every record committed, fsync thread at
  1 s, a checkpoint every 120 mission seconds), the first ``--overhead-s`` mission seconds;
* **size**: journal bytes per vehicle per mission hour (records only; the checkpoint is one file, rewritten);
* **8-hour journal**: both vehicles surveying 1700 m x 250 m each (tracks of the config's length, about
  8.5 hours at 1 m/s; a workspace as deep as it is wide would measure the adaptive planner's spacing rule,
  whose cost grows with the map, rather than the journal), stopped after ``--hours`` hours; then auv1's journal replayed from its start, and from its last checkpoint (what a
  restart does), timed; the checkpoint's size and the time to write one;
* **emulator**: the channel router's pass with and without its checkpoint (pickle, write, rename);
* **distributed** (``--distributed``): ``fleet up`` on a small two-vehicle mission at 10x, journal off and
  on, each agent's CPU seconds (``runtime.cpu_s``) per mission hour.

Run from the repository root: ``python -m bench.bench_journal`` (``--hours 1`` for a quick look). Prints a
table and writes ``bench/out/journal.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.common import machine_info  # noqa: E402
from channel_emulator.channel_model import ChannelModel  # noqa: E402
from channel_emulator.params import channel_params  # noqa: E402
from channel_emulator.runtime.router import arrival_message  # noqa: E402
from fleet.config import Config, load_config  # noqa: E402
from fleet.journal import Journal, JournalIdentity, code_fingerprint, mission_id  # noqa: E402
from fleet.seeds import channel_rng, vehicle_rngs  # noqa: E402
from simulation.vehicle import HelmCommand, VehicleSimulator  # noqa: E402
from vehicle_agent.reading_model import SingleReadingModel  # noqa: E402
from vehicle_agent.runtime.journaled_core import JournaledCore  # noqa: E402

CONFIG = _ROOT / "configs" / "two_vehicles.toml"
OUT = _ROOT / "bench" / "out" / "journal.json"


def _journal(cfg: Config, folder: Path, name: str) -> Journal:
    j = Journal(folder / name, JournalIdentity(kind="agent", name=name, mission=mission_id(cfg)),
                code=code_fingerprint("fleet", "vehicle_agent"))
    j.lock()
    return j


def drive(cfg: Config, folder: Path | None, seconds: float) -> tuple[dict[str, JournaledCore], float, int]:
    """Both vehicles for ``seconds`` of mission time, as their agents feed their cores; (cores, CPU s, frames)."""
    model = SingleReadingModel.from_config(cfg)
    rngs = vehicle_rngs(cfg)
    sims = {n: VehicleSimulator.from_config(cfg, v, rngs[n]) for n, v in cfg.vehicles.items()}
    cores = {n: JournaledCore(n, cfg, model, journal=_journal(cfg, folder, n) if folder else None)
             for n in cfg.vehicles}
    outs = {}
    for n, jc in cores.items():
        jc.open(first_seq=0, epoch_wall_s=None)
        outs[n] = jc.start(sims[n].compass_heading_rad)
    channel = ChannelModel(channel_params(cfg), channel_rng(cfg))
    frames = 0
    cpu0 = time.process_time()
    for _ in range(int(seconds / cfg.estimator.keyframe_s)):
        if all(o is None for o in outs.values()):
            break
        for n, jc in cores.items():
            out = outs[n]
            if out is None:
                continue
            frame = sims[n].step(cfg.estimator.keyframe_s, HelmCommand(out.yaw_rad, out.speed_mps, out.surface))
            step = jc.frame(frame)
            frames += 1
            outs[n] = step.out
            if step.packet is not None:
                pos = {m: (s.truth.east_m, s.truth.north_m, s.truth.depth_m) for m, s in sims.items()}
                channel.transmit(n, frame.t_s, step.packet, pos)
            if jc.checkpoint_due():
                jc.checkpoint({})
        for ev in channel.due(max(s.truth.t_s for s in sims.values())):
            if ev.fate != "dropped":
                cores[ev.receiver].arrival(arrival_message(ev))
    cpu = time.process_time() - cpu0
    for jc in cores.values():
        jc.close()
        if jc.journal is not None:
            jc.journal.unlock()
    return cores, cpu, frames


def overhead(seconds: float) -> dict[str, Any]:
    cfg = load_config(CONFIG, ["journal.checkpoint_every_s=120.0"])
    _, off_cpu, frames = drive(cfg, None, seconds)
    with tempfile.TemporaryDirectory() as d:
        cores, on_cpu, frames_on = drive(cfg, Path(d), seconds)
        sizes = {n: sum(p.stat().st_size for p in (Path(d) / n).glob("segment-*.mcap")) for n in cores}
        ckpt = {n: c.checkpoint_bytes for n, c in cores.items()}
    assert frames == frames_on
    hours = seconds / 3600.0
    return {
        "mission_s": seconds, "keyframes": frames,
        "cpu_ms_per_keyframe_off": 1e3 * off_cpu / frames, "cpu_ms_per_keyframe_on": 1e3 * on_cpu / frames,
        "overhead_pct": 100.0 * (on_cpu - off_cpu) / off_cpu,
        "journal_bytes_per_vehicle_hour": {n: b / hours for n, b in sizes.items()},
        "checkpoint_bytes": ckpt,
    }


def eight_hours(hours: float) -> dict[str, Any]:
    seconds = hours * 3600.0
    sets = [f"mission.max_duration_s={seconds + 10:.0f}", 'vehicles.auv1.workspace="50,-60:1750,-60:1750,-310:50,-310"',
            'vehicles.auv2.workspace="1800,-60:3500,-60:3500,-310:1800,-310"', "vehicles.auv2.start_east_m=1820.0",
            "journal.checkpoint_every_s=120.0"]
    cfg = load_config(CONFIG, sets)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        cores, _, _ = drive(cfg, Path(d), seconds)
        wall = time.perf_counter() - t0
        j = Journal(Path(d) / "auv1", JournalIdentity(kind="agent", name="auv1", mission=mission_id(cfg)),
                    code=code_fingerprint("fleet", "vehicle_agent"))
        size = sum(p.stat().st_size for p in (Path(d) / "auv1").glob("segment-*.mcap"))
        out: dict[str, Any] = {"hours": hours, "keyframes_auv1": cores["auv1"].core.estimator.newest,
                               "mission_wall_s": wall, "journal_bytes_auv1": size,
                               "journal_bytes_per_hour_auv1": size / hours,
                               "checkpoints_auv1": cores["auv1"].checkpoints,
                               "checkpoint_bytes_auv1": cores["auv1"].checkpoint_bytes}
        for label, use in (("from_start", False), ("from_checkpoint", True)):
            t0 = time.perf_counter()
            contents = j.read(use_checkpoint=use)
            read_s = time.perf_counter() - t0
            jc = JournaledCore("auv1", cfg, SingleReadingModel.from_config(cfg), journal=None)
            t1 = time.perf_counter()
            info = jc.resume(contents, on_step=lambda s: None, on_count=lambda n, k: None,
                             on_checkpoint=lambda e: None)
            out[f"replay_{label}"] = {"read_s": read_s, "replay_s": time.perf_counter() - t1,
                                      "records": info.records, "frames": info.frames}
        jc = cores["auv1"]
        jc.journal = _journal(cfg, Path(d) / "again", "auv1")
        jc.open(first_seq=0, epoch_wall_s=None)
        t0 = time.perf_counter()
        jc.checkpoint({})
        out["checkpoint_write_s"] = time.perf_counter() - t0
        jc.close()
    return out


def emulator(transmissions: int) -> dict[str, Any]:
    """The router's pass time with and without writing its checkpoint after each change."""
    from channel_emulator.runtime.router import ChannelRouter, RouterSettings
    from fleet.clock import SimClock
    from fleet.keys import FleetKeys
    from fleet.transport.memory import InMemoryBus
    from fleet.wire.codec import encode
    from fleet.wire.messages import AcousticTx

    cfg = load_config(CONFIG)
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        j = Journal(Path(d) / "emulator", JournalIdentity(kind="emulator", name="emulator", mission="bench"))
        j.lock()
        for label, persist in (("off", None), ("on", lambda data: j.write_checkpoint(0, data, fsync=False))):
            bus = InMemoryBus()
            clock = SimClock()
            keys = FleetKeys("bench")
            router = ChannelRouter(model=ChannelModel(channel_params(cfg), channel_rng(cfg)), vehicles=tuple(cfg.vehicles),
                                   clock=clock, keys=keys, transport=bus.transport("emu"),
                                   settings=RouterSettings(threaded=False, persist=persist))
            router.start()
            pub = bus.transport("agent")
            total = 0.0
            for i in range(transmissions):
                sender = "auv1" if i % 2 == 0 else "auv2"
                clock.advance_to(10.0 * i)
                pub.publish(keys.acoustic_tx(sender), encode(AcousticTx(payload=b"x" * 40, send_time_s=10.0 * i)),
                            reliable=True)
                t0 = time.perf_counter()
                router.poll()
                clock.advance_to(10.0 * i + 5.0)
                router.poll()
                total += time.perf_counter() - t0
            router.close()
            out[f"pass_ms_{label}"] = 1e3 * total / (2 * transmissions)
        out["checkpoint_bytes"] = (Path(d) / "emulator" / "checkpoint.mcap").stat().st_size
        j.unlock()
    return out


def distributed() -> dict[str, Any]:
    """``fleet up`` twice (journal off, on): each agent's CPU seconds per mission hour."""
    import socket

    def port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])

    out: dict[str, Any] = {}
    for label, enabled in (("off", "false"), ("on", "true")):
        with tempfile.TemporaryDirectory() as d:
            sets = ['vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
                    'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"', "planner.turn_margin_m=15.0",
                    f'runtime.router_listen="tcp/127.0.0.1:{port()}"', f'runtime.fleet_id="benchj{label}"',
                    f"journal.enabled={enabled}"]
            cmd = [sys.executable, "-m", "commands.cli", "up", str(CONFIG), "--out", d, "--no-dashboard",
                   "--time-scale", "10", "--start-delay", "6", "--timeout", "300"]
            for s in sets:
                cmd += ["--set", s]
            subprocess.run(cmd, cwd=_ROOT, capture_output=True, text=True, timeout=400, check=True)
            res = json.loads((Path(d) / "result.json").read_text())
            out[label] = {n: {"cpu_s": v["runtime"]["cpu_s"], "mission_s": v["duration_s"],
                              "cpu_s_per_mission_hour": 3600.0 * v["runtime"]["cpu_s"] / v["duration_s"],
                              "path_length_m": v["path_length_m"]}
                          for n, v in res["vehicles"].items()}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--hours", type=float, default=8.0, help="length of the long journal (default 8)")
    p.add_argument("--overhead-s", type=float, default=1200.0, help="mission seconds of the overhead run")
    p.add_argument("--distributed", action="store_true", help="also fleet up with the journal off and on")
    args = p.parse_args()
    res: dict[str, Any] = {"machine": machine_info()}
    res["overhead"] = o = overhead(args.overhead_s)
    print(f"overhead over {o['keyframes']} keyframes: {o['cpu_ms_per_keyframe_off']:.2f} ms/keyframe off, "
          f"{o['cpu_ms_per_keyframe_on']:.2f} on ({o['overhead_pct']:+.1f} %)")
    for n, b in o["journal_bytes_per_vehicle_hour"].items():
        print(f"  {n}: journal {b / 1e6:.2f} MB per mission hour, checkpoint {o['checkpoint_bytes'][n] / 1e6:.2f} MB")
    res["emulator"] = e = emulator(300)
    print(f"emulator pass: {e['pass_ms_off']:.3f} ms without its checkpoint, {e['pass_ms_on']:.3f} ms with "
          f"({e['checkpoint_bytes']} B)")
    res["long"] = lg = eight_hours(args.hours)
    print(f"{lg['hours']:g} h journal of auv1: {lg['keyframes_auv1']} keyframes, {lg['journal_bytes_auv1'] / 1e6:.1f} MB "
          f"({lg['journal_bytes_per_hour_auv1'] / 1e6:.2f} MB/h), made in {lg['mission_wall_s']:.0f} s")
    for label in ("from_start", "from_checkpoint"):
        r = lg[f"replay_{label}"]
        print(f"  replay {label.replace('_', ' ')}: read {r['read_s']:.2f} s + replay {r['replay_s']:.2f} s "
              f"({r['frames']} keyframes)")
    print(f"  checkpoint: {lg['checkpoint_bytes_auv1'] / 1e6:.2f} MB, written in {lg['checkpoint_write_s']:.3f} s")
    if args.distributed:
        res["distributed"] = dist = distributed()
        for label, vs in dist.items():
            for n, v in vs.items():
                print(f"fleet up, journal {label}: {n} {v['cpu_s']:.1f} CPU s over {v['mission_s']:.0f} mission s "
                      f"({v['cpu_s_per_mission_hour']:.0f} CPU s per mission hour), path {v['path_length_m']:.0f} m")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2) + "\n")
    print(f"written {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
