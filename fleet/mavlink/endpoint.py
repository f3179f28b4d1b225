"""MAVLink endpoint strings, spelled as mavutil and MAVProxy spell them::

    udpin:HOST:PORT    bind HOST:PORT; send to every peer heard from in the last peer_timeout_s
    udpout:HOST:PORT   send to HOST:PORT; its replies arrive on the same socket
    tcp:HOST:PORT      connect to a server (a vehicle, SITL, mavsim); reconnect when it goes away
    tcpin:HOST:PORT    listen and accept clients; send to all of them (what SITL does on 5760)

Parsing only: importing this module loads no socket code and no pymavlink (the config imports it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

from fleet.errors import ConfigError

__all__ = [
    "Endpoint",
    "EndpointKind",
    "parse_endpoint",
]

EndpointKind = Literal["udpin", "udpout", "tcp", "tcpin"]
_KINDS: Final[tuple[str, ...]] = ("udpin", "udpout", "tcp", "tcpin")
_UDP_MAX: Final = 65535
_TCP_READ: Final = 65536


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed endpoint string.

    Attributes:
        kind: ``udpin``, ``udpout``, ``tcp`` (client) or ``tcpin`` (server).
        host: host name or address.
        port: port number, 0 to let the system choose (``udpin`` and ``tcpin`` only).
    """

    kind: EndpointKind
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str, *, key: str = "endpoint") -> Endpoint:
    """Parse ``kind:host:port``; errors name ``key`` and the value."""
    parts = text.strip().split(":")
    if len(parts) != 3 or parts[0] not in _KINDS or not parts[1]:
        raise ConfigError(f"{key} must look like udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or "
                          f"tcpin:HOST:PORT, got {text!r}")
    try:
        port = int(parts[2])
    except ValueError as exc:
        raise ConfigError(f"{key} port must be an integer, got {text!r}") from exc
    if not 0 <= port <= 65535 or (port == 0 and parts[0] in ("udpout", "tcp")):
        raise ConfigError(f"{key} port must be in 1..65535, got {text!r}")
    kind: EndpointKind = parts[0]  # type: ignore[assignment]  # checked against _KINDS above
    return Endpoint(kind=kind, host=parts[1], port=port)
