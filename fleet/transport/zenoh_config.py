"""Zenoh configurations of the fleet's processes: the topology that sends every inter-vehicle byte through the emulator.

Topology, for eclipse-zenoh 1.10.2 (measured; ``tests/integration/test_zenoh_topology.py`` checks every
point except the two marked "measured" below, which were tried by hand while writing this module):

* **Agents are peers, each in its own region** (``region_name = "vehicle-<name>"``), and the emulator's
  router lists every vehicle region as its own entry of ``gateway.south``. Since 1.9 a router does not
  relay between plain peers (peers with gossip find each other and connect directly; with gossip off
  they cannot hear each other at all); as the gateway of one south region per vehicle it relays between
  them, and peers of different regions never link. The other layout DESIGN.md names, agents in client
  mode, also routes everything through the router, but a 1.10.2 client cannot open a session while its
  router is down (``zenoh.open`` raises when ``connect/timeout_ms`` expires even with
  ``connect/exit_on_failure = false``, and blocks forever with ``connect/timeout_ms = -1``), whereas a
  peer opens at once and keeps retrying: an agent must keep surveying while the router is away
  (issue 3). So agents are peers; short-lived command-line tools, which should fail fast, are clients
  (the router accepts clients through one more south entry).
* **Agents listen nowhere** (``listen/endpoints = []``): a listening peer accepts a direct connection
  from another peer configured to connect to it, whatever the regions, which would bypass the emulator.
  Hence one session per region: the router does not relay inside a region, and two peers of one
  region that listen nowhere cannot hear each other (measured). Shoreside peers (dashboard,
  simulator) get a region each too (``shore-<name>``).
  Multicast and gossip scouting are off; ``scouting/delay`` is 0 (else every open waits 500 ms).
* **Mutual TLS and access control by identity** (``runtime.security = "mtls"``, the default): the router
  listens on ``tls/`` with its certificate and accepts only sessions whose certificate the fleet's
  authority issued (:mod:`fleet.transport.tls`); its access-control policy names each identity by its
  certificate's common name, under default deny (:mod:`fleet.transport.access_control`): a vehicle
  publishes only its own transmissions, telemetry and setpoints, only the emulator (the router's own
  session) publishes arrivals, events and applied faults, only operators publish fault commands. Pass
  ``security=`` to :func:`router_settings` and ``credentials=`` to the others.
  Without identities (``security = "none"``, asked for by name) the router's policy still relays a
  vehicle's tx key to nobody and accepts no arrival, event or applied-faults key from any remote
  (:func:`~fleet.transport.access_control.remote_policy`), but anyone who reaches it may do the rest.
* **Reconnection**: ``connect/timeout_ms = -1`` with ``connect/exit_on_failure = false`` (1.10.2
  defaults for a peer, set explicitly) retries forever in the background; ``connect/retry`` shortens
  the period (the default backs off to 4 s). Measured: with ``connect/timeout_ms = 0`` a peer whose
  router starts 0.5 s later never connects (do not use 0).
* **The router must list every vehicle**: a peer whose region is not south of the router is not
  connected at all (its session opens, ``session.info.routers_zid()`` stays empty): it fails closed.

Sub-objects that are null in Zenoh's default config (``gateway``, ``connect/retry``,
``access_control``) are inserted whole: ``insert_json5("gateway/south", ...)`` or
``insert_json5("connect/retry/period_init_ms", ...)`` is refused as an unknown key.

Each ``*_settings`` function returns the plain ``{path: value}`` pairs (inspectable, printable for a
container's ``ZENOH_CONFIG``-style use); :func:`build` turns them into a ``zenoh.Config``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

from fleet.credentials import Credentials
from fleet.errors import ConfigError
from fleet.keys import FleetKeys, validate_name
from fleet.transport.access_control import fleet_policy, remote_policy
from fleet.transport.tls import connect_tls, listen_tls

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "DEFAULT_SHORE_PROCESSES",
    "ConnectRetry",
    "RouterSecurity",
    "agent_config",
    "agent_settings",
    "build",
    "router_config",
    "router_settings",
    "shore_config",
    "shore_region",
    "shore_settings",
    "tool_config",
    "tool_settings",
    "vehicle_region",
]

DEFAULT_ROUTER_ENDPOINT: Final = "tcp/127.0.0.1:7447"
DEFAULT_SHORE_PROCESSES: Final[tuple[str, ...]] = ("dashboard", "sim", "recorder")
"""Long-lived shoreside peers the router accepts by default, each in its own region (the recorder,
``fleet record``, only listens)."""

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def vehicle_region(name: str) -> str:
    """The Zenoh region of one vehicle's agent."""
    return f"vehicle-{validate_name(name, 'vehicle name')}"


def shore_region(name: str) -> str:
    """The Zenoh region of one shoreside process (``dashboard``, ``sim``, ``recorder``)."""
    return f"shore-{validate_name(name, 'shore process name')}"


@dataclass(frozen=True, kw_only=True)
class ConnectRetry:
    """How a peer retries its router: first after ``period_init_ms``, backing off to ``period_max_ms``."""

    period_init_ms: int = 250
    period_max_ms: int = 1000
    period_increase_factor: float = 2.0

    def as_json(self) -> dict[str, Any]:
        if not 0 < self.period_init_ms <= self.period_max_ms:
            raise ConfigError(
                f"zenoh.connect.retry must have 0 < period_init_ms <= period_max_ms, got "
                f"{self.period_init_ms} and {self.period_max_ms}"
            )
        if not self.period_increase_factor >= 1.0:
            raise ConfigError(
                f"zenoh.connect.retry.period_increase_factor must be >= 1, got {self.period_increase_factor}"
            )
        return {
            "period_init_ms": self.period_init_ms,
            "period_max_ms": self.period_max_ms,
            "period_increase_factor": self.period_increase_factor,
        }


def _endpoints(value: str | Sequence[str], what: str, *, tls: bool) -> list[str]:
    eps = [value] if isinstance(value, str) else list(value)
    if not eps:
        raise ConfigError(f"{what} must list at least one endpoint such as {DEFAULT_ROUTER_ENDPOINT!r}")
    for ep in eps:
        if not isinstance(ep, str) or not _ENDPOINT.match(ep):
            raise ConfigError(f"{what} endpoint must look like 'tls/HOST:PORT', got {ep!r}")
        if tls and not ep.startswith("tls/"):
            raise ConfigError(f"{what} endpoint {ep!r} must be tls/HOST:PORT with mutual TLS (runtime.security = \"mtls\")")
        if not tls and ep.startswith("tls/"):
            raise ConfigError(f"{what} endpoint {ep!r} is TLS, which needs credentials (runtime.security = \"mtls\")")
    return eps


@dataclass(frozen=True, kw_only=True)
class RouterSecurity:
    """The router's identity and who may do what (mutual TLS with access control by identity).

    Attributes:
        credentials: The emulator's credential (its certificate is what the others verify).
        operators: Identities allowed to publish fault commands.
        revoked: Identities whose certificates the router no longer honours.
    """

    credentials: Credentials
    operators: tuple[str, ...] = ("operator",)
    revoked: tuple[str, ...] = ()


def _common(mode: str, *, shared_memory: bool, lease_ms: int | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "transport/shared_memory/enabled": shared_memory,
    }
    if lease_ms is not None:
        if not 500 <= lease_ms <= 600_000:
            raise ConfigError(f"zenoh lease_ms must be in [500, 600000], got {lease_ms}")
        out["transport/link/tx/lease"] = lease_ms
    return out


def router_settings(
    *,
    listen: str | Sequence[str],
    keys: FleetKeys,
    vehicles: Sequence[str],
    shared_memory: bool = True,
    shore: Sequence[str] = DEFAULT_SHORE_PROCESSES,
    accept_clients: bool = True,
    lease_ms: int | None = None,
    security: RouterSecurity | None = None,
) -> dict[str, Any]:
    """The channel emulator's router.

    Args:
        listen: Endpoint(s) to listen on, such as ``tls/0.0.0.0:7447`` (``tcp/`` without ``security``).
        keys: The fleet's key expressions (for the access-control policy).
        vehicles: Every vehicle name; a vehicle not listed cannot connect (its region is not south).
        shared_memory: Zenoh's same-host shared memory (on for messages >= 3 kB); False for
            network-realistic runs.
        shore: Names of the shoreside peers (each gets its own region, see :func:`shore_settings`).
        accept_clients: Accept client-mode sessions (command-line tools).
        lease_ms: Link lease (a crashed peer's token lapses after it); None keeps Zenoh's 10 s.
        security: Mutual TLS and access control by identity; None: plain TCP, every remote alike.

    Raises:
        ConfigError: No vehicle, a bad name or endpoint, a region listed twice, or names that clash.
    """
    if not vehicles:
        raise ConfigError("the emulator's router needs at least one vehicle")
    regions = [vehicle_region(v) for v in vehicles] + [shore_region(n) for n in shore]
    if len(set(regions)) != len(regions):
        raise ConfigError(f"zenoh regions must be distinct, got {regions}")
    # One south entry per region: a single entry listing several regions makes them one region, whose
    # peers then link directly (measured).
    south: list[dict[str, Any]] = [{"filters": [{"region_names": [r]}]} for r in regions]
    if accept_clients:
        south.append({"filters": [{"modes": ["client"]}]})
    out = _common("router", shared_memory=shared_memory, lease_ms=lease_ms)
    if security is None:
        acl = remote_policy(keys, vehicles)
    else:
        acl = fleet_policy(keys, vehicles, security.operators, revoked=security.revoked)
        out.update(listen_tls(security.credentials))
    out.update(
        {
            "listen/endpoints": _endpoints(listen, "router listen", tls=security is not None),
            "connect/endpoints": [],
            "gateway": {"south": south},
            "access_control": acl,
        }
    )
    return out


def _peer_settings(
    region: str,
    router: str | Sequence[str],
    *,
    shared_memory: bool,
    retry: ConnectRetry,
    lease_ms: int | None,
    credentials: Credentials | None,
) -> dict[str, Any]:
    out = _common("peer", shared_memory=shared_memory, lease_ms=lease_ms)
    if credentials is not None:
        out.update(connect_tls(credentials))
    out.update(
        {
            "region_name": region,
            "connect/endpoints": _endpoints(router, "router", tls=credentials is not None),
            "connect/timeout_ms": -1,
            "connect/exit_on_failure": False,
            "connect/retry": retry.as_json(),
            "listen/endpoints": [],
            "scouting/gossip/enabled": False,
        }
    )
    return out


def agent_settings(
    *,
    vehicle: str,
    router: str | Sequence[str] = DEFAULT_ROUTER_ENDPOINT,
    shared_memory: bool = True,
    retry: ConnectRetry = ConnectRetry(),
    lease_ms: int | None = None,
    credentials: Credentials | None = None,
) -> dict[str, Any]:
    """One vehicle agent: a peer in its own region that reaches the others only through the router.

    The session opens at once whether or not the router is up, and keeps retrying it (also while the
    router refuses its certificate: a peer logs nothing then, so :func:`fleet.credentials.load_credentials`
    checks the credential first). ``credentials``: the vehicle's own, for ``tls/`` endpoints.
    """
    return _peer_settings(
        vehicle_region(vehicle), router, shared_memory=shared_memory, retry=retry, lease_ms=lease_ms,
        credentials=credentials,
    )


def shore_settings(
    *,
    router: str | Sequence[str] = DEFAULT_ROUTER_ENDPOINT,
    name: str = "dashboard",
    shared_memory: bool = True,
    retry: ConnectRetry = ConnectRetry(),
    lease_ms: int | None = None,
    credentials: Credentials | None = None,
) -> dict[str, Any]:
    """A long-lived shoreside process (dashboard, simulator, recorder): a peer alone in region ``shore-<name>``.

    ``name`` must be one of the router's ``shore`` names. One session per region: two peers of one
    region that listen nowhere cannot hear each other (the router does not relay inside a region).
    ``credentials``: the process's identity, for ``tls/`` endpoints (the region is a routing choice, the
    certificate is who it is).
    """
    return _peer_settings(
        shore_region(name), router, shared_memory=shared_memory, retry=retry, lease_ms=lease_ms,
        credentials=credentials,
    )


def tool_settings(
    *,
    router: str | Sequence[str] = DEFAULT_ROUTER_ENDPOINT,
    timeout_ms: int = 3000,
    shared_memory: bool = True,
    credentials: Credentials | None = None,
) -> dict[str, Any]:
    """A short-lived command-line tool (``fleet faults ...``): a client that fails when no router answers.

    Opening raises :class:`~fleet.transport.port.TransportError` after ``timeout_ms`` without a router,
    and also when the router refuses the certificate (Zenoh says only "Unable to connect" either way).
    ``credentials``: the tool's identity (an operator's), for ``tls/`` endpoints.
    """
    if not 0 <= timeout_ms <= 600_000:
        raise ConfigError(f"zenoh tool timeout_ms must be in [0, 600000], got {timeout_ms}")
    out = _common("client", shared_memory=shared_memory, lease_ms=None)
    if credentials is not None:
        out.update(connect_tls(credentials))
    out.update(
        {
            "connect/endpoints": _endpoints(router, "router", tls=credentials is not None),
            "connect/timeout_ms": timeout_ms,
            "connect/exit_on_failure": True,
            "listen/endpoints": [],
        }
    )
    return out


def build(settings: Mapping[str, Any]) -> zenoh.Config:
    """A ``zenoh.Config`` with every ``{path: value}`` pair inserted over Zenoh's defaults.

    Raises:
        ConfigError: Zenoh refused a pair (the message names the path and value).
    """
    import zenoh

    config = zenoh.Config()
    for path, value in settings.items():
        try:
            config.insert_json5(path, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh config {path} = {json.dumps(value)} was refused: {exc}") from exc
    return config


def router_config(**kwargs: Any) -> zenoh.Config:
    """:func:`build` of :func:`router_settings` (same keyword arguments)."""
    return build(router_settings(**kwargs))


def agent_config(**kwargs: Any) -> zenoh.Config:
    """:func:`build` of :func:`agent_settings` (same keyword arguments)."""
    return build(agent_settings(**kwargs))


def shore_config(**kwargs: Any) -> zenoh.Config:
    """:func:`build` of :func:`shore_settings` (same keyword arguments)."""
    return build(shore_settings(**kwargs))


def tool_config(**kwargs: Any) -> zenoh.Config:
    """:func:`build` of :func:`tool_settings` (same keyword arguments)."""
    return build(tool_settings(**kwargs))
