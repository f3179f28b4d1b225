"""A fleet across real network hosts: the router and each vehicle in its own network namespace, over mutual TLS.

The deployment ``docs/runtime.md`` describes, run for real on one machine: three Linux network namespaces
joined by veth pairs on a bridge (addresses of the test's own choosing, inside those namespaces only):

* ``shore`` (10.213.0.1): ``fleet emulator`` listening on ``tls/10.213.0.1:7447``, and ``fleet dashboard``
  bound to 10.213.0.1:8080 (not loopback: it wants the operator's login, checked from auv2's host: without
  the token the login form and no fault console, with it the page and the console's websocket);
* ``auv1`` (10.213.0.11), ``auv2`` (10.213.0.12): the vehicle computer, ``fleet agent`` on MAVLink to its
  autopilot (``fleet mavsim``, on that host's own loopback), both dialling the router over the veth.

Credentials come from ``fleet keys init --host 10.213.0.1``, as an operator would make them. The mission
runs to completion; at mission time 200 s, auv1's host is cut off for 60 mission seconds (its veth taken
down: this kernel has no netem, and the acoustic channel is the emulator's job anyway); with a 1 s link
lease both sides notice, the agent keeps surveying on its own, and rejoins when the link returns.

Needs root and ``ip netns``; skipped with the reason otherwise (CI runs as root). Every namespace and
link it makes has a unique name and is removed at the end, also when the test fails.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest

from commands.up import mavsim_args
from commands.up_results import merge_results
from fleet.config import load_config
from tests.conftest import REPO
from tests.integration.fleet_processes import env, processes_mentioning, started, wait_for, with_sets

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

CONFIG = REPO / "configs" / "two_vehicles_mavlink.toml"
SCALE = 20.0
SUBNET = "10.213.0"
SHORE_IP = f"{SUBNET}.1"
VEHICLE_IP = {"auv1": f"{SUBNET}.11", "auv2": f"{SUBNET}.12"}
ROUTER = f"tls/{SHORE_IP}:7447"
PARTITION_AT_S, PARTITION_S = 200.0, 60.0  # mission seconds


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root to make network namespaces (CI runs as root)"
    if shutil.which("ip") is None:
        return "needs iproute2's `ip` for `ip netns`"
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"`ip netns` is not usable here: {probe.stderr.strip()}"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


class Hosts:
    """Three namespaces on one bridge; every name carries a unique tag, and :meth:`remove` undoes it all."""

    def __init__(self) -> None:
        self.tag = f"ft{os.getpid() % 100000}"
        self.ns = {h: f"{self.tag}-{h}" for h in ("shore", "auv1", "auv2")}
        self.veth = {v: (f"{self.tag}s{i}", f"{self.tag}v{i}") for i, v in enumerate(VEHICLE_IP, start=1)}

    def make(self) -> None:
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        shore, bridge = self.ns["shore"], f"{self.tag}br"
        _ip("-n", shore, "link", "add", bridge, "type", "bridge")
        _ip("-n", shore, "addr", "add", f"{SHORE_IP}/24", "dev", bridge)
        _ip("-n", shore, "link", "set", bridge, "up")
        for vehicle, (shore_end, vehicle_end) in self.veth.items():
            _ip("link", "add", shore_end, "type", "veth", "peer", "name", vehicle_end)
            _ip("link", "set", shore_end, "netns", shore)
            _ip("link", "set", vehicle_end, "netns", self.ns[vehicle])
            _ip("-n", shore, "link", "set", shore_end, "master", bridge, "up")
            _ip("-n", self.ns[vehicle], "addr", "add", f"{VEHICLE_IP[vehicle]}/24", "dev", vehicle_end)
            _ip("-n", self.ns[vehicle], "link", "set", vehicle_end, "up")

    def link(self, vehicle: str, up: bool) -> None:
        _ip("-n", self.ns[vehicle], "link", "set", self.veth[vehicle][1], "up" if up else "down")

    def argv(self, host: str, *fleet: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "commands.cli", *fleet]

    def remove(self) -> None:
        for ns in self.ns.values():  # anything still running in them is ours: stop it, then delete
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        for shore_end, vehicle_end in self.veth.values():  # left in the root namespace by a failed make()
            for name in (shore_end, vehicle_end):
                subprocess.run(["ip", "link", "del", name], capture_output=True)

    def leftovers(self) -> list[str]:
        names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
        return [line for line in (names + links).splitlines() if self.tag in line]


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    reason = _why_not()
    if reason is not None:
        pytest.skip(reason)
    h = Hosts()
    try:
        h.make()
        yield h
    finally:
        h.remove()
        assert h.leftovers() == [], f"namespaces or links left behind: {h.leftovers()}"


_HTTP_PROBE = """
import http.client, json, sys
host, port, token = sys.argv[1], int(sys.argv[2]), sys.argv[3]
def get(target, **headers):
    c = http.client.HTTPConnection(host, port, timeout=30)
    c.request("GET", target, headers=headers)
    r = c.getresponse()
    return r.status, r.getheader("Set-Cookie") or "", r.read()
ws = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
      "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Protocol": "viser-v1"}
page, _, body = get("/")
console, _, _ = get("/", **ws)
wrong, _, _ = get("/?token=wrong-token")
login, cookie, _ = get("/?token=" + token)
session = cookie.split(";", 1)[0]
after, _, body2 = get("/", Cookie=session)
console2, _, _ = get("/", Cookie=session, Origin="http://%s:%d" % (host, port), **ws)
print(json.dumps({"page": page, "console": console, "wrong": wrong, "login": login, "after": after,
                  "console_logged_in": console2, "login_form": b"operator" in body.lower()}))
"""


def _probe_dashboard(hosts: Hosts, from_host: str, token: str) -> dict[str, object]:
    """What an operator's browser on ``from_host`` gets from the dashboard, without and with the token."""
    proc = subprocess.run(["ip", "netns", "exec", hosts.ns[from_host], sys.executable, "-c", _HTTP_PROBE, SHORE_IP,
                           "8080", token], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return dict(json.loads(proc.stdout))


def _mission_times(log: Path, text: str) -> list[float]:
    """Mission time stamps of the log lines that contain ``text``."""
    out = []
    for line in log.read_text().splitlines():
        m = re.match(r"^\S+ mission=([-+][0-9.]+)s (.*)$", line)
        if m and text in m.group(2):
            out.append(float(m.group(1)))
    return out


def test_a_fleet_across_hosts_completes_and_a_cut_off_vehicle_keeps_surveying_and_rejoins(
    hosts: Hosts, tmp_path: Path
) -> None:
    out, creds = tmp_path / "out", tmp_path / "credentials"
    sets = [
        'vehicles.auv1.workspace="50,-60:110,-60:110,-160:50,-160"',
        'vehicles.auv2.workspace="250,-60:310,-60:310,-160:250,-160"',
        "mission.max_duration_s=3000",
        f'runtime.router_listen="{ROUTER}"', f"runtime.time_scale={SCALE}", "runtime.link_lease_ms=1000",
        f'runtime.fleet_id="hosts{os.getpid()}"',
        'vehicles.auv1.mavlink.endpoint="tcp:127.0.0.1:5760"', 'vehicles.auv2.mavlink.endpoint="tcp:127.0.0.1:5760"',
    ]
    cfg = load_config(CONFIG, sets)
    keys = subprocess.run([sys.executable, "-m", "commands.cli", "keys", "init", "--config", str(CONFIG),
                           *with_sets(sets), "--out", str(creds), "--host", SHORE_IP],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert keys.returncode == 0, keys.stderr
    epoch = time.time() + 6.0
    common = ["--config", str(CONFIG), *with_sets(sets), "--epoch", repr(epoch), "--credentials", str(creds)]
    logs = {p: tmp_path / f"{p}.log"
            for p in ("emulator", "dashboard", "mavsim_auv1", "mavsim_auv2", "agent_auv1", "agent_auv2")}
    with ExitStack() as stack:
        emulator = stack.enter_context(started(hosts.argv("shore", "emulator", *common, "--out", str(out)),
                                               logs["emulator"], env=env()))
        stack.enter_context(started(hosts.argv(  # on the shore host's network address: not loopback
            "shore", "dashboard", "--config", str(CONFIG), *with_sets(sets), "--credentials", str(creds),
            "--host", SHORE_IP, "--port", "8080"), logs["dashboard"], env=env()))
        agents = {}
        for name in VEHICLE_IP:
            stack.enter_context(started(hosts.argv(
                name, "mavsim", *common, *mavsim_args(cfg, name), "--router", ROUTER,
                "--truth-log", str(out / f"mavsim_{name}.csv")), logs[f"mavsim_{name}"], env=env()))
            agents[name] = stack.enter_context(started(hosts.argv(
                name, "agent", *common, "--vehicle", name, "--router", ROUTER, "--out", str(out)),
                logs[f"agent_{name}"], env=env()))
        assert wait_for(lambda: "dashboard: operator login required" in logs["dashboard"].read_text(), 60.0), \
            logs["dashboard"].read_text()[-3000:]
        token = re.search(r"\?token=(\S+)", logs["dashboard"].read_text()).group(1)  # type: ignore[union-attr]
        seen = _probe_dashboard(hosts, "auv2", token)
        # The partition: auv1's host loses its link for 60 mission seconds, part-way through the survey.
        time.sleep(max(0.0, epoch + PARTITION_AT_S / SCALE - time.time()))
        assert all(a.poll() is None for a in agents.values()), logs["agent_auv1"].read_text()[-3000:]
        hosts.link("auv1", up=False)
        time.sleep(PARTITION_S / SCALE)
        hosts.link("auv1", up=True)
        for name, a in agents.items():
            assert a.wait(timeout=240) == 0, logs[f"agent_{name}"].read_text()[-3000:]
        assert emulator.wait(timeout=60) == 0, logs["emulator"].read_text()[-3000:]  # it ends once all are done
    assert wait_for(lambda: not processes_mentioning(str(out)), 30.0), processes_mentioning(str(out))  # mavsims stopped

    # The agent on the cut-off host noticed, kept surveying on its own, and rejoined.
    lost = _mission_times(logs["agent_auv1"], "agent auv1: router lost")
    back = _mission_times(logs["agent_auv1"], "agent auv1: router connected (surveyed")
    assert len(lost) == 1 and PARTITION_AT_S <= lost[0] <= PARTITION_AT_S + PARTITION_S, (lost, back)
    assert len(back) == 1 and back[0] >= PARTITION_AT_S + PARTITION_S - 1.0, (lost, back)
    alone = int(re.search(r"surveyed (\d+) keyframes", logs["agent_auv1"].read_text()).group(1))  # type: ignore[union-attr]
    assert alone >= 0.8 * (back[0] - lost[0]) / cfg.estimator.keyframe_s, (alone, lost, back)
    assert _mission_times(logs["agent_auv2"], "router lost") == []  # its teammate's host was never cut off

    # Every piece on its own host, one router between them: the survey completed for both.
    result = merge_results(cfg, out, pictures=False).as_dict()
    assert result["distributed"]["missing_vehicles"] == []
    for name, v in result["vehicles"].items():
        assert v["complete"], (name, v["estimate"])
        assert v["truth"]["fraction_covered"] >= 0.95, (name, v["truth"])
        assert v["acomms"]["sent"] > 0 and v["acomms"]["received"] > 0, (name, v["acomms"])
    counts = result["vehicles"]["auv1"]["runtime"]["counts"]
    assert counts["router_losses"] == 1 and counts["router_connects"] == 2, counts
    access = json.loads((out / "access.json").read_text())
    assert access["denied_total"] == 0, access  # the fleet's own traffic, across hosts, all allowed

    # The dashboard on the shore host's address wants the operator's login: without it, from a vehicle's
    # host, the login form and no fault console; with the printed token, the page and the console.
    assert seen == {"page": 401, "console": 401, "wrong": 401, "login": 303, "after": 200,
                    "console_logged_in": 101, "login_form": True}, seen
