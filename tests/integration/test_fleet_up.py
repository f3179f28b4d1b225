"""``fleet up`` end to end: real router, emulator, simulator and two agent processes, time-scaled.

One survey serves several checks (it is the expensive part): it completes and writes ``result.json``;
every inter-vehicle packet crossed the emulator (its counters equal what the agents published and
received); ``fleet faults set --loss 1.0`` in the middle stops deliveries from the next transmission on
and the counters show it; and no process is left behind. It all runs over mutual TLS with the throwaway
credentials ``fleet up`` makes in ``OUT/credentials``; the test watches as the dashboard's identity and
sets the fault as the operator's.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest

from fleet.keys import FleetKeys
from fleet.process_kit import TIME_PREFIX
from fleet.wire.codec import decode
from fleet.wire.messages import PacketEvent
from tests.integration.fleet_processes import (
    SMALL_TWO,
    TWO,
    Recorder,
    endpoint_sets,
    env,
    fleet_argv,
    make_credentials,
    open_client,
    processes_mentioning,
    started,
    wait_for,
    with_sets,
)

TIME_SCALE = 40.0


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_fleet_up_survey_through_the_emulator_with_a_fault(tmp_path: Path) -> None:
    out = tmp_path / "up"
    sets = [*SMALL_TWO, *endpoint_sets("uptest")]
    ep = next(s for s in sets if s.startswith("runtime.router_listen")).split("=", 1)[1].strip('"')
    keys = FleetKeys("uptest")
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", str(TIME_SCALE), "--no-dashboard",
                      "--start-delay", "3", "--timeout", "200", *with_sets(sets))
    events = Recorder()
    # A machine whose kernel cache is cold (a fresh install): `fleet up` compiles before mission time 0.
    with started(argv, tmp_path / "up.log", env=env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))) as up:
        client = open_client(ep, 240.0, out / "credentials")
        try:
            client.subscribe(keys.emulator_events, lambda k, p: events.add(decode(p, PacketEvent)))

            def delivered() -> list[PacketEvent]:
                return [e for e in events.snapshot() if e.kind == "rx" and e.fate != "dropped"]

            assert wait_for(lambda: len(delivered()) >= 6, 120.0), "no deliveries through the emulator"
            fault = subprocess.run(
                fleet_argv("faults", "set", "--config", str(TWO), "--loss", "1.0", "--timeout", "15",
                           "--credentials", str(out / "credentials"), *with_sets(sets)),
                capture_output=True, text=True, timeout=30, cwd=Path(__file__).parents[2], env=env(),
            )
            assert fault.returncode == 0, fault.stderr
            applied_at_s = float(fault.stdout.split("mission time ")[1].split(" s")[0])
            rc = up.wait(timeout=200)
        finally:
            client.close()
    log = (tmp_path / "up.log").read_text()
    assert rc == 0, log
    assert "results:" in log and "emulator: router" in log and "agent auv1" in log and "sim:" in log
    # The kernels were compiled into the fresh cache before the epoch, and no agent compiled any after it.
    compiled = re.search(r"^kernels: \d+ signatures of \d+ kernels ready in [0-9.]+ s \(0 from the cache, (\d+) compiled; "
                         rf"cache {re.escape(str(tmp_path / 'numba'))}", log, re.M)
    assert compiled and int(compiled[1]) > 0, log[:2000]
    assert log.index("kernels:") < log.index("mission time 0 in")
    # The terminal shows the mission's progress; every line of the pieces' logs carries wall and mission time.
    assert re.search(r"^mission \d+ s: estimated coverage auv1 [0-9.]+ %, auv2 [0-9.]+ %$", log, re.M), log[-2000:]
    for piece in ("agent_auv1", "agent_auv2", "sim", "emulator"):
        lines = [x for x in (out / "logs" / f"{piece}.log").read_text().splitlines() if x.strip()]
        stamped = [x for x in lines if TIME_PREFIX.match(x)]
        assert lines and len(stamped) == len(lines), (piece, [x for x in lines if not TIME_PREFIX.match(x)][:3])
        assert any("mission=+" in x for x in stamped), piece  # the mission clock, once it is known

    # Shutdown leaves nothing behind.
    assert wait_for(lambda: not processes_mentioning(str(out)), 10.0), processes_mentioning(str(out))

    result = json.loads((out / "result.json").read_text())
    traffic = result["traffic"]
    for name, v in result["vehicles"].items():
        for field in ("path_length_m", "duration_s", "complete", "estimate", "truth", "gps_fixes",
                      "final_cov_trace_m2", "final_position_error_m", "acomms", "rejected"):
            assert field in v, (name, field)
        assert v["duration_s"] > 300 and v["path_length_m"] > 300
        assert v["truth"]["fraction_covered"] > 0.9, (name, v["truth"])
        assert (out / f"{name}_estimate_coverage.png").exists() and (out / f"{name}_tracks.png").exists()
        counts = v["runtime"]["counts"]
        kernels = v["runtime"]["kernels"]
        assert kernels["compiled"] == 0 and kernels["from_cache"] > 0, (name, kernels)
        agent_log = (out / "logs" / f"agent_{name}.log").read_text()
        assert re.search(rf"agent {name}: core ready at mission time [0-9.]+ s in [0-9.]+ s \(\d+ kernel signatures "
                         r"from the cache, 0 compiled\)", agent_log), agent_log[:2000]
        assert "were compiled after the mission started" not in agent_log
        # Every packet an agent published was processed by the emulator, and only those.
        refused = sum(traffic["refused_by"].get(name, {}).values())
        assert counts["tx_published"] == traffic["transmitted_by"].get(name, 0) + refused > 0
        assert counts["tx_published"] == counts.get("tx_accepted", 0) + counts.get("tx_refused", 0)
        # The core made a packet for every slot; those met too late (catching up) or with no router stayed here.
        assert v["acomms"]["sent"] == counts["tx_published"] + counts.get("tx_late", 0) + counts.get("tx_no_router", 0)
        # Every arrival an agent got was delivered by the emulator on its link, and all of them arrived.
        other = next(n for n in result["vehicles"] if n != name)
        link = traffic["links"][f"{other}>{name}"]
        got = sum(counts.get(f"rx_{f}", 0) for f in ("delivered", "partial", "range_only"))
        assert got == link["delivered"] + link["partial"] + link["range_only"] > 0
    # sent = delivered + dropped by reason, exactly; the fault's drops are counted under its model.
    assert traffic["sent"] == (traffic["delivered"] + traffic["partial"] + traffic["range_only"]
                               + sum(traffic["dropped"].values()) + traffic["pending"])
    rx = [e for e in events.snapshot() if e.kind == "rx"]
    after = [e for e in rx if e.send_time_s >= applied_at_s]
    assert after, "no transmission after the fault"
    assert all(e.fate == "dropped" and e.reason == "bernoulli" for e in after), after
    assert traffic["dropped"].get("bernoulli", 0) >= len(after)
    # Within one slot: nothing sent after the command (plus one slot for a transmission already taken) arrives.
    slot_s = 10.0
    assert not [e for e in rx if e.fate != "dropped" and e.send_time_s >= applied_at_s + slot_s]


@pytest.mark.timeout(180)
def test_killing_the_launcher_leaves_no_process(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    sets = [*SMALL_TWO, *endpoint_sets("killtest")]
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", "10", "--no-dashboard", *with_sets(sets))
    with started(argv, tmp_path / "up.log", env=env()) as up:
        # emulator, two agents, simulator (after `fleet compile`: up to a minute on a cold kernel cache)
        assert wait_for(lambda: len(processes_mentioning(str(out))) >= 5, 100.0), (tmp_path / "up.log").read_text()
        os.kill(up.pid, signal.SIGKILL)
        up.wait(timeout=10)
        assert wait_for(lambda: not processes_mentioning(str(out)), 30.0), [
            p.cmdline() for p in processes_mentioning(str(out))
        ]


@pytest.mark.timeout(200)
def test_ctrl_c_stops_every_process_and_still_writes_results(tmp_path: Path) -> None:
    out = tmp_path / "stopped"
    sets = [*SMALL_TWO, *endpoint_sets("inttest")]
    argv = fleet_argv("up", str(TWO), "--out", str(out), "--time-scale", "20", "--no-dashboard",
                      "--start-delay", "2", *with_sets(sets))
    with started(argv, tmp_path / "up.log", env=env()) as up:
        log = tmp_path / "up.log"
        assert wait_for(lambda: "mission time 0" in log.read_text(), 100.0), log.read_text()
        # Let the survey run a while: both agents past a minute of mission (their progress lines), however
        # long a loaded machine takes to start them.
        def surveying(name: str) -> bool:
            agent_log = out / "logs" / f"agent_{name}.log"
            return agent_log.exists() and re.search(rf"progress {name}: mission [1-9]\d+ s", agent_log.read_text()) is not None

        assert wait_for(lambda: surveying("auv1") and surveying("auv2"), 60.0), log.read_text()
        os.kill(up.pid, signal.SIGINT)
        rc = up.wait(timeout=60)
    assert rc == 130, log.read_text()
    assert wait_for(lambda: not processes_mentioning(str(out)), 10.0)
    result = json.loads((out / "result.json").read_text())
    for v in result["vehicles"].values():
        assert v["runtime"]["finished"] is False and v["duration_s"] > 10


def test_faults_without_an_emulator_is_a_one_line_error(tmp_path: Path) -> None:
    sets = endpoint_sets("nofleet")
    creds = make_credentials(tmp_path / "credentials")
    proc = subprocess.run(
        fleet_argv("faults", "show", "--config", str(TWO), "--timeout", "1", "--credentials", str(creds),
                   *with_sets(sets)),
        capture_output=True, text=True, timeout=30, env=env(),
    )
    assert proc.returncode == 1  # a failure at run time, not a usage error
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: no router answered"), proc.stderr
