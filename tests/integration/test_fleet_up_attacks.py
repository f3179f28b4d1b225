"""The attacks of the security review, replayed against ``fleet up`` on its defaults; each fails and the mission completes.

One ``fleet up`` (mutual TLS with the throwaway credentials it makes, the dashboard on loopback, the small
two-vehicle survey) serves every check, as ``test_fleet_up.py`` shares one survey. While it runs, the test:

* **without a credential** (the review's setting): opens a client to read ``**`` (refused: no session),
  over plain TCP to the TLS port (refused), with a certificate of another authority named ``auv1``
  (refused), and a peer that claims region ``vehicle-auv1`` (its session opens, never reaches the router,
  receives nothing), which then floods every agent key with 10^4 payloads (none reach an agent);
* **with a valid identity that is not the owner** (auv2's certificate, and a certificate of the fleet's
  authority that names no identity): a fault command for 100 % loss, three forged packets on auv1's
  transmit key, 30 forged keyframes on ``sim/frames/auv1`` and one with index 9,999,999, a setpoint for
  auv1 with ``seq = 2**40``, auv1's status "done", a forged arrival on auv1's receive key, and a peer with
  auv2's certificate in region ``vehicle-auv1``: every one denied by the router, which logs it;
* **with the owner's identity, garbage** (10^4 random and mutated payloads per key, at most 512 B; 4 kB for
  transmissions, so that a mutated one is still larger than any modem rate carries): the
  simulator's keyframes for auv1, auv1's setpoints, transmissions and each of its telemetry topics: every
  payload is rejected and counted where it lands (the dashboard keeps only the newest telemetry per key,
  so it counts what it decoded), and nothing crashes. The keys only the emulator may publish get theirs
  in ``test_flood.py``, where nothing stands in between.

Then the mission completes for both vehicles, with the position errors of a fleet nobody attacked.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet.certificate_authority import CertificateAuthority
from fleet.credentials import load_credentials
from fleet.errors import ConfigError
from fleet.keys import FleetKeys
from fleet.transport import zenoh_config
from fleet.transport.port import TransportError
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire import packet
from fleet.wire.codec import decode, encode
from fleet.wire.messages import (
    AcousticRx,
    AcousticTx,
    FaultCommand,
    FaultsApplied,
    PacketEvent,
    Setpoint,
    SimFrame,
    Status,
)
from tests.garbage import FLOOD, garbage
from tests.integration.fleet_processes import (
    SMALL_TWO,
    TWO,
    Recorder,
    endpoint_sets,
    env,
    fleet_argv,
    processes_mentioning,
    router_of,
    started,
    wait_for,
    with_sets,
)

pytestmark = [pytest.mark.slow]
TIME_SCALE = 10.0  # the floods (7 x 10^4 payloads) end well before the survey does, even on a loaded machine
FLEET = "attacks"
K = FleetKeys(FLEET)


# ------------------------------------------------------------------------------------------- sessions


def _client_settings(ep: str, tls: dict[str, Any]) -> dict[str, Any]:
    """An attacker's own client config (not the fleet's builders, which refuse TLS without a credential)."""
    return {"mode": "client", "connect/endpoints": [ep], "connect/timeout_ms": 1500, "connect/exit_on_failure": True,
            "scouting/multicast/enabled": False, "scouting/delay": 0, "transport/shared_memory/enabled": False,
            **{f"transport/link/tls/{k}": v for k, v in tls.items()}}


def _peer_settings(ep: str, region: str, tls: dict[str, Any]) -> dict[str, Any]:
    return {"mode": "peer", "region_name": region, "connect/endpoints": [ep], "connect/timeout_ms": -1,
            "connect/exit_on_failure": False, "listen/endpoints": [], "scouting/multicast/enabled": False,
            "scouting/gossip/enabled": False, "scouting/delay": 0, "transport/shared_memory/enabled": False,
            **{f"transport/link/tls/{k}": v for k, v in tls.items()}}


def _open(settings: dict[str, Any]) -> ZenohTransport:
    return ZenohTransport(zenoh_config.build(settings), name="attacker").start()


def _as(ep: str, creds: Path, identity: str) -> ZenohTransport:
    cfg = zenoh_config.tool_config(router=ep, timeout_ms=1500, shared_memory=False,
                                   credentials=load_credentials(creds, identity))
    return ZenohTransport(cfg, name=identity).start()


def _as_when_up(ep: str, creds: Path, identity: str, timeout_s: float = 60.0) -> ZenohTransport:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return _as(ep, creds, identity)
        except (TransportError, ConfigError):  # not up yet, or fleet up still writing its credentials
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


# ------------------------------------------------------------------------------------------- payloads


def _flood(t: ZenohTransport, key: str, payloads: list[bytes]) -> None:
    for i in range(0, len(payloads), 500):  # paced a little: the fleet is running in real time
        for p in payloads[i : i + 500]:
            t.publish(key, p, reliable=True)
        time.sleep(0.02)


def _forged_packet(slot: int) -> bytes:
    """A well-formed packet from auv1 (valid CRC) with a range of 2.5 km and a GPS fix 900 m away."""
    pc = packet.PoseChange(1.0, 0.0, 0.0, np.diag([0.01, 0.01, 0.001]))
    mate = packet.TeammateReport(vehicle=1, ack=True, contact_slot=None, since_contact=pc,
                                 range=packet.RangeReport(their_slot=max(0, slot - 1), range_m=2500.0, since_rx=pc))
    fix = packet.FixReport(fix_time_s=10.0 * slot, east_m=900.0, north_m=900.0, sigma_m=0.5,
                           since_fix=packet.PoseChange.identity())
    return packet.encode(packet.CoopPacket(sender=0, slot=slot, depth_m=5.0, teammates=(mate,), fix=fix), 2)


def _status(vehicle: str, done: bool) -> bytes:
    return encode(Status(vehicle=vehicle, t_s=100.0, mode="done" if done else "survey", east_m=0.0, north_m=0.0,
                         heading_rad=0.0, cov_xy_m2=np.eye(2), path_length_m=1.0, covered_fraction=1.0,
                         acomms_sent=0, acomms_received=0, router_connected=True, done=done))


def _frame(vehicle: str, index: int) -> bytes:
    return encode(SimFrame(vehicle=vehicle, index=index, t_s=float(index), dt_s=1.0, dvl_forward_mps=5.0,
                           dvl_left_mps=3.0, compass_heading_rad=1.0, depth_m=0.0, gps=None))


# ------------------------------------------------------------------------------------------- the run


@dataclass
class Attacked:
    out: Path
    rc: int
    log: str
    refused: dict[str, str] = field(default_factory=dict)  # attack -> the error that refused it
    squatter_connected: bool = True
    squatter_got: int = -1
    auv2_got: list[str] = field(default_factory=list)
    auv2_replies: int = -1
    fault_answers: list[str] = field(default_factory=list)
    deliveries_after_attack: int = 0
    floods: dict[str, int] = field(default_factory=dict)


def _no_credential_attacks(run: Attacked, ep: str, creds: Path, tmp: Path) -> ZenohTransport:
    """Sessions without a fleet credential: refused, or (a peer) never connected. Returns the squatting peer."""
    ca = str(creds / "ca.pem")
    rogue = CertificateAuthority.create("another authority")
    rogue.issue_into(tmp / "rogue", "auv1")
    tcp_ep = ep.replace("tls/", "tcp/", 1)
    attempts = {
        "no certificate": _client_settings(ep, {"root_ca_certificate": ca}),
        "plain tcp": _client_settings(tcp_ep, {}),
        "another authority": _client_settings(ep, {"root_ca_certificate": ca, "enable_mtls": True,
                                                   "connect_certificate": str(tmp / "rogue" / "auv1.pem"),
                                                   "connect_private_key": str(tmp / "rogue" / "auv1.key")}),
    }
    for name, settings in attempts.items():
        try:
            _open(settings).close()
        except TransportError as exc:
            run.refused[name] = str(exc)
    # A peer that claims auv1's region listens; another floods every agent key (a session hears its own puts,
    # so the listener publishes nothing).
    squatter = _open(_peer_settings(ep, "vehicle-auv1", {"root_ca_certificate": ca}))
    flooder = _open(_peer_settings(ep, "vehicle-auv2", {"root_ca_certificate": ca}))
    got = Recorder()
    squatter.subscribe(K.everything, lambda k, p: got.add(k))
    rng = np.random.default_rng(1)
    for key in (K.acoustic_rx("auv1"), K.sim_frames("auv1"), K.acoustic_tx("auv1"), K.faults_set):
        _flood(flooder, key, garbage(_frame("auv1", 5), rng))
    time.sleep(1.0)
    run.squatter_connected = bool(squatter.session.info.routers_zid() or flooder.session.info.routers_zid())
    run.squatter_got = len(got.snapshot())
    flooder.close()
    return squatter


def _wrong_identity_attacks(run: Attacked, ep: str, creds: Path) -> list[ZenohTransport]:
    """auv2's valid certificate used against auv1 and the fleet; a certificate naming no identity."""
    auv2, spy = _as(ep, creds, "auv2"), _as(ep, creds, "auv2")  # the spy only listens (a session hears itself)
    got = Recorder()
    spy.subscribe(K.everything, lambda k, p: got.add(k))
    auv2.publish(K.faults_set, encode(FaultCommand(request_id="attack", loss_model="bernoulli", loss_probability=1.0)),
                 reliable=True)
    for slot in (60, 62, 64):  # three forged packets on auv1's transmit key (auv1 owns even slots)
        auv2.publish(K.acoustic_tx("auv1"), encode(AcousticTx(payload=_forged_packet(slot), send_time_s=10.0 * slot,
                                                             seq=slot)), reliable=True)
    for k in range(400, 430):
        auv2.publish(K.sim_frames("auv1"), _frame("auv1", k), reliable=True)
    auv2.publish(K.sim_frames("auv1"), _frame("auv1", 9_999_999), reliable=True)
    auv2.publish(K.setpoint("auv1"), encode(Setpoint(vehicle="auv1", t_s=500.0, seq=2**40, yaw_rad=2.0, speed_mps=1.0,
                                                     surface=False, recording=False)), reliable=True)
    auv2.publish(K.telemetry("auv1", "status"), _status("auv1", True), reliable=True)
    for _ in range(2):  # its own key: allowed, and contradicted by the real agent's next status
        auv2.publish(K.telemetry("auv2", "status"), _status("auv2", True), reliable=True)
    auv2.publish(K.acoustic_rx("auv1"), encode(AcousticRx(
        packet_id=1, sender="auv2", receiver="auv1", fate="delivered", reason=None, send_time_s=0.0,
        arrival_time_s=1.0, rate=1, n_bytes=10, airtime_s=0.5, payload=b"x" * 10, frames=(b"x" * 10,),
        frame_mask=(True,))),
        reliable=True)
    run.auv2_replies = len(auv2.get(K.sim_history("auv1", 0), timeout_s=2.0)) + len(auv2.get(K.all_state, timeout_s=2.0))
    squat = ZenohTransport(zenoh_config.build({**zenoh_config.agent_settings(
        vehicle="auv1", router=ep, shared_memory=False, credentials=load_credentials(creds, "auv2"))}),
        name="auv2-as-auv1").start()
    squat.publish(K.acoustic_tx("auv1"), encode(AcousticTx(payload=_forged_packet(66), seq=66)), reliable=True)
    CertificateAuthority.load(creds).issue_into(creds.parent / "stranger", "stranger")
    for f in ("ca.pem",):
        (creds.parent / "stranger" / f).write_bytes((creds / f).read_bytes())
    stranger = _as(ep, creds.parent / "stranger", "stranger")
    stranger.publish(K.faults_set, encode(FaultCommand(request_id="stranger", blackout=True)), reliable=True)
    time.sleep(1.5)
    run.auv2_got = sorted(set(got.snapshot()))
    return [auv2, spy, squat, stranger]


def _garbage_floods(run: Attacked, ep: str, creds: Path) -> list[ZenohTransport]:
    """Each key's owner floods it with garbage: counted where it lands."""
    rng = np.random.default_rng(2)
    sim, auv1 = _as(ep, creds, "sim"), _as(ep, creds, "auv1")
    plan = {
        "frames": (sim, K.sim_frames("auv1"), _frame("zzzzzzzz", 5)),
        "setpoint": (auv1, K.setpoint("auv1"), encode(Setpoint(vehicle="zzzzzzzz", t_s=1.0, seq=1, yaw_rad=0.0,
                                                                speed_mps=1.0, surface=False, recording=False))),
        # larger than the frames of any modem rate (2 kB at rate 5), whatever a mutation makes of its rate
        "tx": (auv1, K.acoustic_tx("auv1"), encode(AcousticTx(payload=bytes(3000), seq=1))),
    }
    plan.update({f"telemetry_{t}": (auv1, K.telemetry("auv1", t), _status("zzzzzzzz", False))  # type: ignore[arg-type]
                 for t in ("map", "graph", "plan", "status")})
    for name, (t, key, base) in plan.items():
        _flood(t, key, garbage(base, rng, max_bytes=4096 if name == "tx" else 512))
        run.floods[name] = FLOOD
    return [sim, auv1]


@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory) -> Attacked:
    tmp = tmp_path_factory.mktemp("attacks")
    out = tmp / "up"
    sets = [*SMALL_TWO, *endpoint_sets(FLEET)]
    ep, creds = router_of(sets), out / "credentials"
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", str(TIME_SCALE), "--start-delay", "8",
                      "--timeout", "400", *with_sets(sets))
    run = Attacked(out=out, rc=-1, log="")
    sessions: list[ZenohTransport] = []
    with started(argv, tmp / "up.log", env=env(FLEET_STRICT="0")) as up:  # deployed: rejections counted
        try:
            op = _as_when_up(ep, creds, "operator")
            dash = _as_when_up(ep, creds, "dashboard")
            sessions += [op, dash]
            events = Recorder()
            dash.subscribe(K.emulator_events, lambda k, p: events.add(decode(p, PacketEvent)))
            op.subscribe(K.faults_applied, lambda k, p: run.fault_answers.append(decode(p, FaultsApplied).request_id))
            assert wait_for(lambda: sum(e.kind == "rx" and e.fate != "dropped" for e in events.snapshot()) >= 2, 120.0)
            sessions.append(_no_credential_attacks(run, ep, creds, tmp))
            sessions += _wrong_identity_attacks(run, ep, creds)
            mark = len(events.snapshot())
            sessions += _garbage_floods(run, ep, creds)
            run.rc = up.wait(timeout=400)
            run.deliveries_after_attack = sum(e.kind == "rx" and e.fate != "dropped" for e in events.snapshot()[mark:])
        finally:
            for s in sessions:
                s.close()
    run.log = (tmp / "up.log").read_text()
    assert wait_for(lambda: not processes_mentioning(str(out)), 30.0), processes_mentioning(str(out))
    return run


def _json(run: Attacked, name: str) -> Any:
    return json.loads((run.out / name).read_text())


# ------------------------------------------------------------------------------------------- checks


def test_the_mission_completes_as_if_nobody_attacked(attacked: Attacked) -> None:
    assert attacked.rc == 0, attacked.log[-3000:]
    result = _json(attacked, "result.json")
    for name, v in result["vehicles"].items():
        assert v["complete"], (name, v["estimate"])
        assert v["truth"]["fraction_covered"] > 0.9, (name, v["truth"])
        assert v["final_position_error_m"] < 30.0, (name, v["final_position_error_m"])  # 266 m to 930 m when open
    assert attacked.deliveries_after_attack > 0  # the forged 100 % loss never applied: packets still land
    assert result["emulator"]["stats"].get("faults_applied", 0) == 0


def test_no_session_without_a_credential_of_the_fleet(attacked: Attacked) -> None:
    assert set(attacked.refused) == {"no certificate", "plain tcp", "another authority"}, attacked.refused
    assert all("Unable to connect" in e for e in attacked.refused.values()), attacked.refused
    assert attacked.squatter_connected is False and attacked.squatter_got == 0  # a region name is no identity
    log = (attacked.out / "logs" / "emulator.log").read_text()
    assert "peer sent no certificates" in log and "UnknownIssuer" in log, log[-3000:]


def test_a_valid_identity_is_denied_what_is_not_its_own_and_the_router_logs_it(attacked: Attacked) -> None:
    denied = _json(attacked, "access.json")["denied"]
    for key in (K.faults_set, K.acoustic_tx("auv1"), K.sim_frames("auv1"), K.setpoint("auv1"),
                K.telemetry("auv1", "status"), K.acoustic_rx("auv1")):
        assert f"auv2: Put on {key}" in denied, (key, denied)
    assert f"stranger: Put on {K.faults_set}" in denied or _json(attacked, "access.json")["unknown_sessions"] >= 1
    log = (attacked.out / "logs" / "emulator.log").read_text()
    assert f"access denied: auv2 may not Put on {K.faults_set}" in log
    assert f"access denied: auv2 may not Put on {K.acoustic_rx('auv1')}" in log  # another vehicle's arrival
    assert "attack" not in attacked.fault_answers and "stranger" not in attacked.fault_answers
    assert attacked.auv2_replies == 0  # no keyframe history nor state of another vehicle
    own = {K.acoustic_rx("auv2"), K.sim_frames("auv2"), K.faults_applied}
    assert set(attacked.auv2_got) <= own, set(attacked.auv2_got) - own  # no truth, events, auv1's data


def test_nothing_forged_reaches_the_agents_or_the_simulator(attacked: Attacked) -> None:
    result = _json(attacked, "result.json")
    for name in ("auv1", "auv2"):
        rt = _json(attacked, f"agent_{name}.json")["runtime"]
        assert rt["rejected"] == {}, (name, rt["rejected"])  # no forged arrival or report on its rx key
    sim = _json(attacked, "sim.json")
    assert "guidance_from_the_future" not in sim["rejected"]  # the seq 2**40 never reached it
    assert result["vehicles"]["auv2"]["runtime"]["counts"].get("router_losses", 0) == 0


def test_every_garbage_payload_is_counted_where_it_lands_and_nothing_crashes(attacked: Attacked) -> None:
    """Each key's 10^4 payloads, every one rejected (or dropped from a full queue) and counted by its reader."""
    frames = _json(attacked, "agent_auv1.json")["driver_stats"]  # the simulator's keyframes, at the agent
    assert sum(frames["rejected"].values()) + frames["queue_overflow"] == FLOOD, frames
    sim = _json(attacked, "sim.json")  # auv1's setpoints, at the simulator; a full mailbox drops its oldest,
    # counted: flood payloads, and the few real setpoints that shared the mailbox with them (at most one a keyframe)
    drops, rejected = sim["callback_drops"].get("guidance_mailbox_full", 0), sum(sim["rejected"].values())
    assert 0 <= rejected + drops - FLOOD <= min(drops, sim["vehicles"]["auv1"]["frames"]), sim["callback_drops"]
    emu = _json(attacked, "traffic.json")  # auv1's transmissions, at the emulator: undecodable, or refused
    router, refused = emu["router"], emu["traffic"]["refused_by"].get("auv1", {})
    counted = (sum(router["rejected"].values()) + refused.get("too_large", 0) + refused.get("bad_rate", 0)
               + router["callback_drops"].get("acoustic_tx_queue_full", 0))
    assert counted == FLOOD and refused.get("too_large", 0) > 0, (router, refused)
    emulator_log = (attacked.out / "logs" / "emulator.log").read_text()  # auv1's status, at the emulator
    m = re.search(r"emulator: status watch rejected (\d+) statuses", emulator_log)
    assert m is not None and int(m.group(1)) == FLOOD, emulator_log[-2000:]
    dash = (attacked.out / "logs" / "dashboard.log").read_text()  # auv1's telemetry, at the dashboard
    m = re.search(r"dashboard: stopped; rejected (\d+) payloads", dash)
    assert m is not None and 0 < int(m.group(1)) <= 4 * FLOOD, dash[-2000:]
