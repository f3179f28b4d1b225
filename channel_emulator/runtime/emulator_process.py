"""``fleet emulator``: the channel emulator process, the fleet's Zenoh router with the acoustic channel inside.

Builds the channel from ``[channel]`` (TDMA slots owned by the vehicles in config order, the loss model of
:func:`~channel_emulator.loss_models.loss_from`), seeds its model from the mission seed, keeps mission time
on a :class:`~fleet.clock.ScaledClock` at ``runtime.time_scale`` (epoch: ``--epoch``, else now; served to
the fleet on ``emulator/clock``), and runs a :class:`~channel_emulator.runtime.router.ChannelRouter` listening on
``runtime.router_listen`` (or ``--listen``). It runs until SIGINT/SIGTERM, or until every vehicle's agent
reported its survey finished (a ``Status`` with ``done``) and has left (its liveliness token is gone:
the agent still writes its results and closes its session after its last status, through this router;
at most ``_LEAVE_GRACE_S`` is waited for that); then it writes the traffic summary (``traffic.json``)
into ``--out``.

**Checkpoint.** With ``--out`` (and ``journal.enabled``) the channel's state is kept in
``OUT/journal/emulator/checkpoint.mcap``, rewritten after every change before anyone hears of it: the
model's counters, the faults in force, the copies on the water, which agents finished, and the mission
epoch. An emulator started again (``fleet up`` restarts it after a crash; or by hand with the same
command) takes it up and says so in one line: the final traffic accounting covers the whole mission, a
fault set before the crash still applies, and copies that were due while it was down are dropped
``emulator_down``. A checkpoint of another mission or one that cannot be read is refused in one line
(``--fresh`` sets it aside).

Concurrency: the router has its own owner thread; this module's main thread only waits. The status and
liveliness callbacks only record vehicle names (``_done_lock`` guards the sets).
"""

from __future__ import annotations

import argparse
import json
import logging
import pickle
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from channel_emulator.channel_model import ChannelModel
from channel_emulator.params import channel_params
from channel_emulator.runtime.router import ChannelRouter, RouterSettings
from fleet import process_kit
from fleet.clock import ScaledClock
from fleet.config import Config
from fleet.identities import EMULATOR
from fleet.journal import Fsyncer, Journal, JournalError, JournalIdentity, code_fingerprint, mission_id
from fleet.keys import FleetKeys
from fleet.rejections import RejectionCounter
from fleet.seeds import channel_rng
from fleet.transport.access_log import AccessLog
from fleet.transport.port import LatestState
from fleet.transport.zenoh_config import RouterSecurity
from fleet.wire.codec import MessageDecoder, encode
from fleet.wire.messages import MissionClock, Status

__all__ = ["main", "make_router"]

_log = logging.getLogger(__name__)

def make_router(
    cfg: Config,
    clock: ScaledClock,
    *,
    listen: str,
    summary_path: Path | None,
    strict: bool | None = None,
    security: RouterSecurity | None = None,
    persist: Callable[[bytes], None] | None = None,
) -> ChannelRouter:
    """The channel router of this fleet, listening on ``listen`` (not started); ``security``: its identity and
    the fleet's access control (None: plain TCP); ``persist``: where its checkpoint goes (None: nowhere)."""
    model = ChannelModel(channel_params(cfg), channel_rng(cfg))  # the in-process runner's stream
    return ChannelRouter(
        model=model,
        vehicles=tuple(cfg.vehicles),
        clock=clock,
        keys=FleetKeys(cfg.runtime.fleet_id),
        listen=listen,
        settings=RouterSettings(
            shared_memory=cfg.runtime.shared_memory,
            initial_positions={n: (v.start_east_m, v.start_north_m, 0.0) for n, v in cfg.vehicles.items()},
            summary_path=summary_path,
            # A declared send time (the slot start) is trusted for the whole slot: an agent busy with a
            # global update publishes its packet late, but the range must come from the slot start.
            max_send_lag_s=cfg.channel.tdma_slot_s,
            strict=strict,
            security=security,
            lease_ms=cfg.runtime.link_lease_ms,
            persist=persist,
        ),
    )


_LEAVE_GRACE_S = 10.0  # wall s an agent may take from its last status to leaving


class _DoneWatch:
    """Records which vehicles reported their survey finished and whose agents are up (callbacks only record).

    A vehicle's status comes only from its own identity (the router's access control lets nobody else
    publish on its key), and the *latest* one counts: a "done" that its agent's next status contradicts
    (a forged or corrupted one) is undone. It becomes final when the agent leaves after it.
    """

    def __init__(self, keys: FleetKeys, vehicles: Sequence[str]) -> None:
        self._keys = keys
        self._vehicles = frozenset(vehicles)
        self._agent_keys = {keys.alive("agent", v): v for v in vehicles}
        self._done_lock = threading.Lock()  # guards done, final, alive, rejections and _decoder
        self.rejections = RejectionCounter("emulator status watch", strict=False)
        self._decoder = MessageDecoder("emulator status watch", rejections=self.rejections)
        self.done: set[str] = set()
        self.final: set[str] = set()
        self.alive: set[str] = set()
        self.changed = threading.Event()

    def on_join(self, key: str) -> None:
        name = self._agent_keys.get(key)
        if name is not None:
            with self._done_lock:
                self.alive.add(name)

    def on_leave(self, key: str) -> None:
        name = self._agent_keys.get(key)
        if name is not None:
            with self._done_lock:
                self.alive.discard(name)
                if name in self.done:
                    self.final.add(name)

    @property
    def all_left(self) -> bool:
        with self._done_lock:
            return not self.alive

    def snapshot(self) -> set[str]:
        with self._done_lock:
            return set(self.done)

    def restore(self, done: set[str]) -> None:
        with self._done_lock:
            self.done |= done & self._vehicles

    def on_status(self, key: str, payload: bytes) -> None:
        name = self._keys.parse_vehicle(key)
        if name not in self._vehicles:
            return
        with self._done_lock:
            msg = self._decoder.decode(payload, Status)  # counted even once final: every bad one is
            if msg is None:
                return
            if msg.vehicle != name:
                self.rejections.reject("status_vehicle_mismatch", f"{msg.vehicle!r} on {name!r}'s key")
                return
            if name in self.final:
                return
            if msg.done:
                self.done.add(name)
            else:
                self.done.discard(name)
                self.changed.set()

    @property
    def all_done(self) -> bool:
        with self._done_lock:
            return self.done == self._vehicles


def router_security(cfg: Config, credentials: str | None) -> RouterSecurity | None:
    """The router's identity and the fleet's access control from ``[runtime]`` (None with ``security = "none"``)."""
    creds = process_kit.credentials_for(cfg, credentials, EMULATOR)
    if creds is None:
        return None
    return RouterSecurity(credentials=creds, operators=cfg.runtime.operators, revoked=cfg.runtime.revoked)


def _report_access(access: AccessLog, out: Path | None) -> None:
    """One line on what access control denied; ``access.json`` in ``out``."""
    s = access.summary()
    if out is not None:
        (out / "access.json").write_text(json.dumps(s, indent=2, sort_keys=True) + "\n")
    who = sorted({k.split(":", 1)[0] for k in s["denied"]})
    process_kit.say(
        f"emulator: access control denied {s['denied_total']} messages"
        + (f" from {', '.join(who)}" if who else "")
        + (f"; {s['unknown_sessions']} sessions with no identity of this fleet" if s["unknown_sessions"] else "")
    )
def _say_restored(router: ChannelRouter) -> None:
    c = router.counters
    faults = router.summary()["router"]["faults_active"]
    process_kit.say(
        f"emulator: resumed from its checkpoint: {c.transmitted} transmissions and {c.sent} copies so far, "
        f"{c.pending} copies were on the water; faults in force: {len(faults) or 'none'}"
        + "".join(f"; {_fault_text(f)}" for f in faults))


def _fault_text(f: Mapping[str, Any]) -> str:
    link = "every link" if f.get("link") is None else "-".join(f["link"])
    parts = [link]
    if f.get("loss") is not None:
        params = ", ".join(f"{k} {v:g}" for k, v in f["loss"]["params"])
        parts.append(f"loss {f['loss']['kind']} ({params})")
    for key in ("rate", "blackout", "range_limit_m"):
        if f.get(key) is not None:
            parts.append(f"{key} {f[key]}")
    return " ".join(parts)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet emulator", description="The acoustic channel emulator with the fleet's Zenoh router."
    )
    process_kit.add_common_args(p)
    p.add_argument("--listen", help="endpoint to listen on (default runtime.router_listen), e.g. tcp/0.0.0.0:7447")
    p.add_argument("--no-exit-when-done", action="store_true", help="keep running after every agent finished")
    p.add_argument("--journal", help="folder of the emulator's checkpoint (default OUT/journal/emulator)")
    p.add_argument("--fresh", action="store_true",
                   help="set an existing checkpoint aside (renamed, never deleted) and start the channel anew")
    return p


class _Checkpoint:
    """The emulator's checkpoint: the channel (counters, faults in force, copies on the water), which agents
    reported their survey finished, and the mission epoch; rewritten after every change, before anyone
    hears of it (:class:`~channel_emulator.runtime.router.RouterSettings` ``persist``), fsynced at most
    every ``journal.fsync_interval_s``.

    Concurrency: :meth:`write` runs on the router's owner thread; the rest on the main thread, before it.
    """

    def __init__(self, cfg: Config, folder: Path, watch: _DoneWatch) -> None:
        self.journal = Journal(folder, JournalIdentity(kind="emulator", name="emulator", mission=mission_id(cfg)),
                               code=code_fingerprint("fleet", "channel_emulator"))
        self._watch = watch
        self._interval_s = cfg.journal.fsync_interval_s
        self._fsyncer: Fsyncer | None = None
        self.epoch_wall_s: float | None = None
        self.writes = 0

    def open(self, *, fresh: bool) -> dict[str, Any] | None:
        """Lock the folder; the state it holds (None: none).

        Raises:
            JournalError: It is another mission's, or its checkpoint cannot be used (one line).
        """
        if fresh:
            moved = self.journal.set_aside()
            if moved is not None:
                process_kit.say(f"emulator: --fresh: the checkpoint is set aside as {moved}")
        self.journal.lock()
        contents = self.journal.read()
        if contents.checkpoint is None:
            if contents.notes:
                self.journal.unlock()
                raise JournalError(f"emulator: {contents.notes[0]}: its counts and faults would be lost; "
                                   "give --fresh to set it aside and start the channel anew")
            return None
        state: dict[str, Any] = pickle.loads(contents.checkpoint)
        return state

    def write(self, router_state: bytes) -> None:
        """Replace the checkpoint (on the router's owner thread: no fsync here, a thread of its own does that)."""
        state = {"router": router_state, "done": self._watch.snapshot(), "epoch_wall_s": self.epoch_wall_s}
        self.journal.write_checkpoint(0, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL),
                                      fsync=self._interval_s == 0)
        if self._fsyncer is None and self._interval_s > 0:
            self._fsyncer = Fsyncer(self._interval_s, path=self.journal.folder / "checkpoint.mcap")
        self.writes += 1

    def close(self) -> None:
        if self._fsyncer is not None:
            self._fsyncer.close()
        self.journal.unlock()


def _open_checkpoint(
    cfg: Config, args: argparse.Namespace, out: Path | None, watch: _DoneWatch
) -> tuple[_Checkpoint | None, dict[str, Any] | None]:
    folder = Path(args.journal) if args.journal else (out / "journal" / "emulator" if out is not None else None)
    if folder is None or not cfg.journal.enabled:
        process_kit.say("emulator: no checkpoint (no --out, or journal.enabled is false): a crash loses its counts")
        return None, None
    ckpt = _Checkpoint(cfg, folder, watch)
    return ckpt, ckpt.open(fresh=args.fresh)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    cfg = process_kit.config_from_args(args)
    listen = args.listen or cfg.runtime.router_listen
    epoch = process_kit.parse_epoch(args.epoch)
    out = process_kit.out_dir(args.out)
    keys = FleetKeys(cfg.runtime.fleet_id)
    watch = _DoneWatch(keys, tuple(cfg.vehicles))
    security = router_security(cfg, args.credentials)
    ckpt, state = _open_checkpoint(cfg, args, out, watch)
    if state is not None and state.get("epoch_wall_s") is not None:
        if epoch is not None and abs(epoch - state["epoch_wall_s"]) > 1e-3:
            raise JournalError(f"emulator: the checkpoint is of the mission whose time 0 was {state['epoch_wall_s']!r}, "
                               f"not --epoch {epoch!r}; give that epoch, or --fresh")
        epoch = state["epoch_wall_s"]
    clock = process_kit.clock_from_epoch(cfg, epoch)
    if ckpt is not None:
        ckpt.epoch_wall_s = clock.epoch_wall_s
    try:
        return _serve(cfg, args, listen, clock, keys, out, watch, ckpt, state, security)
    finally:
        if ckpt is not None:
            ckpt.close()


def _serve(cfg: Config, args: argparse.Namespace, listen: str, clock: ScaledClock, keys: FleetKeys,
           out: Path | None, watch: _DoneWatch, ckpt: _Checkpoint | None, state: dict[str, Any] | None,
           security: RouterSecurity | None) -> int:
    summary: dict[str, Any]
    summary_path = out / "traffic.json" if out is not None else None
    with process_kit.StopOnSignal() as sig, AccessLog(stamp=process_kit.time_stamp) as access:
        router = make_router(cfg, clock, listen=listen, summary_path=summary_path, security=security,
                             persist=ckpt.write if ckpt is not None else None)
        if state is not None:
            router.restore(state["router"])
            watch.restore(set(state.get("done", ())))
            _say_restored(router)
        with router:
            t = router.transport
            served = LatestState(t, keys.clock)
            served.update(keys.clock, encode(MissionClock(epoch_wall_s=clock.epoch_wall_s, time_scale=clock.scale)))
            status_sub = t.subscribe(keys.all_status, watch.on_status)
            alive_sub = t.liveliness_subscribe(keys.all_alive, watch.on_join, watch.on_leave)
            process_kit.say(
                f"emulator: router on {listen}, {len(cfg.vehicles)} vehicles ({', '.join(cfg.vehicles)}), "
                f"TDMA {cfg.channel.tdma_slot_s:g} s, loss {cfg.channel.loss_model} {cfg.channel.loss_probability:g}, "
                f"{clock.scale:g}x real time, "
                + ("mutual TLS, access by identity" if security is not None else "NO TLS, no identities")
            )
            all_done_at: float | None = None
            try:
                while not sig.event.is_set():
                    if router.failure is not None:
                        break
                    if not args.no_exit_when_done and watch.all_done:
                        if all_done_at is None:
                            all_done_at = time.monotonic()
                            process_kit.say("emulator: every agent finished its survey")
                        if watch.all_left or time.monotonic() - all_done_at > _LEAVE_GRACE_S:
                            break
                    elif all_done_at is not None:  # a later status said otherwise
                        all_done_at = None
                        process_kit.say("emulator: an agent reported its survey not finished after all")
                    sig.event.wait(0.05 if all_done_at is not None else 0.2)
            finally:
                alive_sub.close()
                status_sub.close()
                served.close()
        summary = router.close()
        _report_access(access, out)
        process_kit.say(f"emulator: status watch rejected {watch.rejections.total} statuses {watch.rejections.as_dict()}")
    tr = summary["traffic"]
    dropped = ", ".join(f"{k} {v}" for k, v in tr["dropped"].items()) or "none"
    process_kit.say(
        f"emulator: {tr['transmitted']} transmissions, {tr['sent']} copies: delivered {tr['delivered']}, "
        f"partial {tr['partial']}, range only {tr['range_only']}, dropped {dropped}"
        + (f"; summary {summary_path}" if summary_path is not None else "")
    )
    if summary_path is None:
        print(json.dumps(summary["traffic"], sort_keys=True))
    return 0
