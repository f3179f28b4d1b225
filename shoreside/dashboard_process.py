"""``fleet dashboard --config X``: the shoreside dashboard, served to the browser by viser.

It joins the fleet's Zenoh router as a shoreside peer (region ``shore-dashboard``: it opens at once and
keeps retrying while the router is down), catches up on the latest state, subscribes to the agents'
telemetry, the simulator's truth and the emulator's events, and publishes fault settings. It binds to
``[runtime].dashboard_host`` (127.0.0.1 unless told otherwise) and prints ``dashboard: http://HOST:PORT``.

It joins as the ``dashboard`` identity, which may read but publish nothing; its fault console publishes
as an operator, over a session of its own (:mod:`shoreside.dashboard_access`). Bound to any address but
loopback (or serving HTTPS) it sits behind the operator's login (:mod:`shoreside.operator_gate`): viser
listens on loopback only, and the printed address carries the token (``?token=...``) unless the
operator's password is configured.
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

from fleet import process_kit
from fleet.config import Config, load_config
from fleet.errors import ConfigError, FleetError
from fleet.keys import FleetKeys
from fleet.transport.port import Transport, TransportError
from fleet.transport.zenoh_transport import ZenohTransport
from fleet.wire.codec import encode
from fleet.wire.messages import FaultCommand
from shoreside.dashboard_access import DashboardAccess
from shoreside.operator_gate import GateSettings, LoginCheck, OperatorGate, requires_login
from shoreside.operator_session import OperatorSession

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
        access: Its identity, its console's operator, the login and HTTPS (default: from ``[runtime]``,
            credentials from ``runtime.credentials``).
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
        access: DashboardAccess | None = None,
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
        self.access = access
        self.gate: OperatorGate | None = None
        self._console: OperatorSession | None = None

    @property
    def transport(self) -> Transport:
        assert self._transport is not None
        return self._transport

    def publish_fault(self, cmd: FaultCommand) -> None:
        """Send a fault command as the console's operator (the dashboard's own identity may not).

        Raises:
            TransportError: No operator session (not connected yet, or no operator credential here).
        """
        if self._console is None:
            raise TransportError("the fault console has no operator credential on this host")
        self._console.publish(self.keys.faults_set, encode(cmd))

    def _open_sessions(self) -> None:
        """Its own session (unless given one) as the dashboard; the fault console's as the operator."""
        if self.access is None:
            self.access = DashboardAccess.from_config(self.cfg, None)
        if self._transport is None:
            from fleet.transport.zenoh_config import shore_config

            self._transport = ZenohTransport(
                shore_config(router=self.router, name="dashboard", shared_memory=self.cfg.runtime.shared_memory,
                             credentials=self.access.credentials),
                name="dashboard",
            ).start()
        if self.access.console_enabled:
            self._console = OperatorSession(self.router, self.access.operator_credentials).start()

    def _serve_where(self) -> tuple[str, int]:
        """Where viser listens: as asked, or loopback behind the login gate."""
        access = self.access
        assert access is not None
        if requires_login(self.host) or access.https:
            return "127.0.0.1", 0
        return self.host, self.port

    def _start_gate(self, viser_port: int) -> None:
        access = self.access
        assert access is not None
        if (self.host, self.port) == self._serve_where():
            return
        settings = GateSettings(host=self.host, port=self.port, upstream_port=viser_port, operator=access.operator,
                                certificate=access.certificate, private_key=access.private_key)
        try:
            self.gate = OperatorGate(settings, LoginCheck(access.secret)).start()
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot serve the dashboard on {self.host}:{self.port}: {exc}") from exc
        self.port = self.gate.port

    def start(self) -> Dashboard:
        import viser

        from shoreside.feed import TelemetryFeed
        from shoreside.state import FleetState
        from shoreside.ui import DashboardApp, DashboardSettings, frame_table
        from vehicle_agent.sensor_curve import SensorCurve
        from vehicle_agent.workspace import Workspace

        cfg = self.cfg
        try:
            self._open_sessions()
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
                    viser_host, viser_port = self._serve_where()
                    server = viser.ViserServer(host=viser_host, port=viser_port, label="fleet dashboard", verbose=False)
            except OSError as exc:
                raise ConfigError(f"cannot serve the dashboard on {self.host}:{self.port}: {exc}") from exc
            if self._serve_where() == (self.host, self.port):
                self.port = int(server.get_port())
            else:
                self._start_gate(int(server.get_port()))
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
        """Where operators open it (with the login token, when one was made here)."""
        if self.gate is None:
            return f"http://{self.host}:{self.port}"
        assert self.access is not None
        return self.gate.url + (f"/?token={self.access.secret}" if self.access.secret_is_token else "")

    def close(self) -> None:
        if self.gate is not None:
            self.gate.close()
        if self._console is not None:
            self._console.close()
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
    p.add_argument("--router", help="Zenoh router endpoint, tls/HOST:PORT (default [runtime].router_connect)")
    process_kit.add_credentials_arg(p)
    p.add_argument("--https-certificate", help="PEM certificate: serve over HTTPS (default [runtime].dashboard_certificate)")
    p.add_argument("--https-key", help="its PEM private key (default [runtime].dashboard_private_key)")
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

    access = DashboardAccess.from_config(cfg, args.credentials, certificate=args.https_certificate,
                                         private_key=args.https_key)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Dashboard(cfg, host=args.host, port=args.port, router=args.router, catch_up=not args.no_catch_up,
                       access=access) as d:
            print(f"dashboard: {d.url}", flush=True)
            _say_access(d)
            while not stop.wait(0.5):
                if d.app.failure is not None:
                    print(f"error: the dashboard's render thread failed: {d.app.failure}", file=sys.stderr)
                    return 1
            _say_counts(d)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def _say_access(d: Dashboard) -> None:
    """One line on who may use it and as whom its console acts."""
    a = d.access
    assert a is not None
    console = f"fault console acts as {a.operator}" if a.console_enabled else "fault console read-only (no operator credential)"
    if d.gate is None:
        print(f"dashboard: open to whoever reaches {d.host} (loopback); {console}", flush=True)
    else:
        how = "the token in its address above" if a.secret_is_token else "the password of runtime.dashboard_password"
        print(f"dashboard: operator login required ({how}); {console}", flush=True)


def _say_counts(d: Dashboard) -> None:
    """What it rejected and refused, when it stops (bad input is counted, never fatal)."""
    rejected = d.feed.rejections.as_dict() if d.feed is not None else {}
    login = d.gate.stats() if d.gate is not None else {}
    print(f"dashboard: stopped; rejected {sum(rejected.values())} payloads {rejected}; login {login}", flush=True)
