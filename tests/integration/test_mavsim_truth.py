"""``fleet mavsim --router``: the truth reaches a subscriber on the fleet's Zenoh router, as Truth messages."""

from __future__ import annotations

import queue
import sys

from fleet.keys import FleetKeys
from fleet.transport import zenoh_config
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import decode
from fleet.wire.messages import Truth
from tests.conftest import REPO
from tests.integration.mavlink_survey import process
from tests.integration.test_fleet_up_mavlink import free_port


def test_mavsim_publishes_its_truth_over_zenoh() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = FleetKeys("default")
    got: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=1000)
    router_cfg = zenoh_config.router_config(listen=ep, keys=keys, vehicles=["auv1"], shared_memory=False)
    with ZenohTransport(router_cfg, name="router") as router:
        router.subscribe(keys.all_truth, lambda k, p: got.put_nowait((k, p)) if not got.full() else None)
        args = [sys.executable, "-m", "simulation.mavsim_process", "--config", str(REPO / "configs" / "single_auv.toml"),
                "--vehicle", "auv1", "--listen", "tcp:127.0.0.1:0", "--time-scale", "10", "--router", ep]
        with process(args):
            key, payload = got.get(timeout=20.0)
            truths = [decode(payload, Truth)]
            while len(truths) < 5:
                truths.append(decode(got.get(timeout=10.0)[1], Truth))
    assert key == keys.truth("auv1")
    assert all(t.vehicle == "auv1" for t in truths)
    assert [t.t_s for t in truths] == sorted(t.t_s for t in truths)
    assert abs(truths[0].east_m - 70.0) < 5.0 and abs(truths[0].north_m + 30.0) < 5.0  # the configured start
