"""``fleet dashboard --config X``: the shoreside dashboard, served to the browser by viser.

It joins the fleet's Zenoh router as a shoreside peer (region ``shore-dashboard``: it opens at once and
keeps retrying while the router is down), catches up on the latest state, subscribes to the agents'
telemetry, the simulator's truth and the emulator's events, and publishes fault settings. It binds to
``[runtime].dashboard_host`` (127.0.0.1 unless told otherwise) and prints ``dashboard: http://HOST:PORT``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from fleet.config import Config, load_config
from fleet.errors import ConfigError, FleetError
from fleet.keys import FleetKeys
from fleet.transport.port import Transport
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import encode
from fleet.wire.messages import FaultCommand

__all__ = ["Dashboard", "main"]

_log = logging.getLogger(__name__)


class Dashboard:
    """The whole dashboard process: Zenoh session, feed, state, viser server; a context manager.

    Args:
        cfg: The fleet's config.
        host, port: Where to serve the browser (defaults from ``[runtime]``).
        router: The router endpoint (default ``[runtime].connect_endpoint``).
        transport: Use this open transport instead of opening a Zenoh session (not closed here).
        catch_up: Query the latest state on start.
    """

    def __init__(
        self,
        cfg: Config,
        *,
        host: str | None = None,
        port: int | None = None,
        router: str | None = None,
        transport: Transport | None = None,
        catch_up: bool = True,
    ) -> None:
        self.cfg = cfg
        self.host = host or cfg.runtime.dashboard_host
        self.port = cfg.runtime.dashboard_port if port is None else port
        self.router = router or cfg.runtime.connect_endpoint
        self.keys = FleetKeys(cfg.runtime.fleet_id)
        self._transport = transport
        self._owns_transport = transport is None
        self._catch_up = catch_up
        self.app: Any = None
        self.feed: Any = None
        self._token: Any = None

    @property
    def transport(self) -> Transport:
        assert self._transport is not None
        return self._transport

    def publish_fault(self, cmd: FaultCommand) -> None:
        self.transport.publish(self.keys.faults_set, encode(cmd), reliable=True)

    def start(self) -> Dashboard:
        import viser

        from shoreside.feed import TelemetryFeed
        from shoreside.state import FleetState
        from shoreside.ui import DashboardApp, DashboardSettings, frame_table
        from vehicle_agent.sensor_curve import SensorCurve
        from vehicle_agent.workspace import Workspace

        cfg = self.cfg
        try:
            if self._transport is None:
                from fleet.transport.zenoh_config import shore_config

                self._transport = ZenohTransport(
                    shore_config(router=self.router, name="dashboard", shared_memory=cfg.runtime.shared_memory),
                    name="dashboard",
                ).start()
            workspaces = {n: Workspace.from_polygon(v.polygon, cfg.coverage.cell_m) for n, v in cfg.vehicles.items()}
            state = FleetState(
                keys=self.keys,
                vehicles=tuple(cfg.vehicles),
                workspaces=workspaces,
                curve=SensorCurve.from_config(cfg),
                w_th=cfg.coverage.w_th,
                time_scale=cfg.runtime.time_scale,
                sound_speed_mps=cfg.channel.sound_speed_mps,
                max_range_m=cfg.channel.max_range_m,
            )
            self.feed = TelemetryFeed(self.transport, self.keys).start()
            try:
                with contextlib.redirect_stdout(sys.stderr):  # viser prints a banner: stdout is ours
                    server = viser.ViserServer(host=self.host, port=self.port, label="fleet dashboard", verbose=False)
            except OSError as exc:
                raise ConfigError(f"cannot serve the dashboard on {self.host}:{self.port}: {exc}") from exc
            self.port = int(server.get_port())
            self.app = DashboardApp(
                server=server,
                state=state,
                feed=self.feed,
                publish=self.publish_fault,
                workspaces=workspaces,
                frame_bytes=frame_table(),
                settings=DashboardSettings(
                    title=cfg.mission.name,
                    w_th=cfg.coverage.w_th,
                    map_rate_hz=cfg.runtime.map_rate_hz,
                    catch_up=self._catch_up,
                ),
            ).start()
            self._token = self.transport.declare_liveliness(self.keys.alive("dashboard", f"dashboard-{os.getpid()}"))
        except BaseException:
            self.close()
            raise
        return self

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def close(self) -> None:
        if self.app is not None:
            with contextlib.redirect_stdout(sys.stderr):
                self.app.close()
        if self.feed is not None:
            self.feed.close()
        if self._token is not None:
            self._token.close()
        if self._owns_transport and self._transport is not None:
            self._transport.close()

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet dashboard", description="The shoreside dashboard in the browser.")
    p.add_argument("--config", required=True, help="the fleet's TOML config")
    p.add_argument("--host", help="address to serve on (default [runtime].dashboard_host, 127.0.0.1)")
    p.add_argument("--port", type=int, help="port to serve on (default [runtime].dashboard_port)")
    p.add_argument("--router", help="Zenoh router endpoint, tcp/HOST:PORT (default [runtime].router_connect)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="config override")
    p.add_argument("--no-catch-up", action="store_true", help="do not query the latest state on start")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the dashboard until interrupted (SIGINT / SIGTERM); 0 on a clean stop, 1 if rendering failed."""
    args = _parser().parse_args(list(argv) if argv is not None else None)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    cfg = load_config(args.config, args.set)
    if args.port is not None and not 0 <= args.port <= 65535:
        raise FleetError(f"--port must be a TCP port in [0, 65535], got {args.port}")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Dashboard(cfg, host=args.host, port=args.port, router=args.router, catch_up=not args.no_catch_up) as d:
            print(f"dashboard: {d.url}", flush=True)
            while not stop.wait(0.5):
                if d.app.failure is not None:
                    print(f"error: the dashboard's render thread failed: {d.app.failure}", file=sys.stderr)
                    return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
