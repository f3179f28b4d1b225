"""``fleet mavsim --router``: the truth reaches a subscriber on the fleet's Zenoh router, as Truth messages,
published as the simulator's identity over mutual TLS."""

from __future__ import annotations

import queue
import sys
from pathlib import Path

from fleet.credentials import load_credentials
from fleet.keys import FleetKeys
from fleet.transport import zenoh_config
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import decode
from fleet.wire.messages import Truth
from tests.conftest import REPO
from tests.integration.fleet_processes import make_credentials
from tests.integration.mavlink_survey import process
from tests.integration.test_fleet_up_mavlink import free_port


def test_mavsim_publishes_its_truth_over_zenoh(tmp_path: Path) -> None:
    ep = f"tls/127.0.0.1:{free_port()}"
    keys = FleetKeys("default")
    got: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=1000)
    creds = make_credentials(tmp_path / "credentials", vehicles=("auv1",))
    security = zenoh_config.RouterSecurity(credentials=load_credentials(creds, "emulator"))
    router_cfg = zenoh_config.router_config(listen=ep, keys=keys, vehicles=["auv1"], shared_memory=False,
                                            security=security)
    with ZenohTransport(router_cfg, name="router") as router:
        router.subscribe(keys.all_truth, lambda k, p: got.put_nowait((k, p)) if not got.full() else None)
        args = [sys.executable, "-m", "simulation.mavsim_process", "--config", str(REPO / "configs" / "single_auv.toml"),
                "--vehicle", "auv1", "--listen", "tcp:127.0.0.1:0", "--time-scale", "10", "--router", ep,
                "--credentials", str(creds)]
        with process(args):
            key, payload = got.get(timeout=20.0)
            truths = [decode(payload, Truth)]
            while len(truths) < 5:
                truths.append(decode(got.get(timeout=10.0)[1], Truth))
    assert key == keys.truth("auv1")
    assert all(t.vehicle == "auv1" for t in truths)
    assert [t.t_s for t in truths] == sorted(t.t_s for t in truths)
    assert abs(truths[0].east_m - 70.0) < 5.0 and abs(truths[0].north_m + 30.0) < 5.0  # the configured start
