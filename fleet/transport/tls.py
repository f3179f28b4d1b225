"""Zenoh's TLS settings for one process: mutual TLS from a checked :class:`~fleet.credentials.Credentials`.

Measured with eclipse-zenoh 1.10.2 (``transport/link/tls``): the router listens on ``tls/HOST:PORT``
with ``root_ca_certificate`` (it verifies the clients' certificates against it), ``listen_certificate``,
``listen_private_key`` and ``enable_mtls``; every other process connects with ``root_ca_certificate``
(it verifies the router's certificate and its name: an IP endpoint needs that IP in the router's
certificate), ``connect_certificate``, ``connect_private_key`` and ``enable_mtls``, which it needs too: a
client sends its certificate only with ``enable_mtls = true``, and a router without mTLS never asks for
one, so the access-control policy would know nobody. Refused, as measured: no certificate, one from
another authority, an expired one, plain ``tcp/`` to the TLS port, and a client that does not trust the
router's authority. ``close_link_on_expiration`` ends an established link when its certificate expires
(Zenoh's default keeps it).

The values are file paths (Zenoh also takes ``*_base64`` forms; giving both is refused).
"""

from __future__ import annotations

from typing import Any, Final

from fleet.credentials import Credentials

__all__ = ["TLS_PREFIX", "connect_tls", "listen_tls"]

TLS_PREFIX: Final = "transport/link/tls/"


def listen_tls(credentials: Credentials) -> dict[str, Any]:
    """The router's side: its certificate, and the CA that the connecting processes' certificates must chain to."""
    return {
        f"{TLS_PREFIX}root_ca_certificate": str(credentials.ca_certificate),
        f"{TLS_PREFIX}listen_certificate": str(credentials.certificate),
        f"{TLS_PREFIX}listen_private_key": str(credentials.private_key),
        f"{TLS_PREFIX}enable_mtls": True,
        f"{TLS_PREFIX}close_link_on_expiration": True,
    }


def connect_tls(credentials: Credentials) -> dict[str, Any]:
    """A connecting process's side: its certificate, and the CA the router's certificate must chain to."""
    return {
        f"{TLS_PREFIX}root_ca_certificate": str(credentials.ca_certificate),
        f"{TLS_PREFIX}connect_certificate": str(credentials.certificate),
        f"{TLS_PREFIX}connect_private_key": str(credentials.private_key),
        f"{TLS_PREFIX}enable_mtls": True,
        f"{TLS_PREFIX}verify_name_on_connect": True,
        f"{TLS_PREFIX}close_link_on_expiration": True,
    }
