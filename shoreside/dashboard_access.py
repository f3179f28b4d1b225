"""Who the dashboard is and who may use it: its own identity, the operator its fault console acts as, the login, HTTPS.

* **Its identity** (``dashboard``) reads the fleet; it may publish nothing (:mod:`fleet.transport.access_control`).
* **The operator** (``runtime.dashboard_operator``, default the first of ``runtime.operators``): the fault
  console publishes as that identity, over a session of its own (:mod:`shoreside.operator_session`). Without
  that operator's credential on this host the console cannot change the channel (it says so).
* **The login** (:mod:`shoreside.operator_gate`): bound to any address but loopback, or serving HTTPS, the
  dashboard asks for the operator's secret: ``runtime.dashboard_password`` (or ``FLEET_DASHBOARD_PASSWORD``),
  else a random token printed at start.
* **HTTPS** with ``runtime.dashboard_certificate`` and ``runtime.dashboard_private_key`` (or the command
  line's ``--https-certificate`` / ``--https-key``).
"""

from __future__ import annotations

import logging
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet import process_kit
from fleet.config import Config
from fleet.credentials import CredentialError, Credentials
from fleet.identities import DASHBOARD

__all__ = ["DashboardAccess"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DashboardAccess:
    """The dashboard's identity, its console's operator, its login secret and its HTTPS files.

    Attributes:
        credentials: The dashboard's own credential (None without security).
        operator: The operator identity the fault console acts as.
        operator_credentials: That operator's credential; None without security, or when this host has none
            (then :attr:`console_enabled` is False).
        console_enabled: Whether the fault console can publish at all.
        secret: The operator's login secret (a password, or the token printed at start).
        secret_is_token: The secret was made here (print it), not configured.
        certificate, private_key: HTTPS files, or None.
    """

    credentials: Credentials | None
    operator: str
    operator_credentials: Credentials | None
    console_enabled: bool
    secret: str
    secret_is_token: bool
    certificate: Path | None = None
    private_key: Path | None = None

    @classmethod
    def from_config(
        cls, cfg: Config, folder: str | None, *, certificate: str | None = None, private_key: str | None = None
    ) -> DashboardAccess:
        """From ``[runtime]``, ``--credentials`` (``folder``) and the HTTPS options.

        Raises:
            CredentialError: The dashboard's own credential is missing or bad (with mutual TLS).
        """
        rt = cfg.runtime
        own = process_kit.credentials_for(cfg, folder, DASHBOARD)
        operator, op_creds, enabled = rt.console_operator, None, True
        if own is not None:
            try:
                op_creds = process_kit.credentials_for(cfg, folder, operator)
            except CredentialError as exc:
                enabled = False
                _log.warning("fault console: no credential of operator %s on this host, it cannot change the "
                             "channel: %s", operator, exc)
        return cls(credentials=own, operator=operator, operator_credentials=op_creds, console_enabled=enabled,
                   **_login(cfg, certificate, private_key))

    @classmethod
    def on_local_bus(cls, cfg: Config) -> DashboardAccess:
        """A dashboard on an in-memory bus (``fleet replay --mcap``): no identity to join as and no channel to
        change, so no fault console; the login and HTTPS as :meth:`from_config` has them."""
        return cls(credentials=None, operator=cfg.runtime.console_operator, operator_credentials=None,
                   console_enabled=False, **_login(cfg, None, None))

    @property
    def https(self) -> bool:
        return self.certificate is not None


def _login(cfg: Config, certificate: str | None, private_key: str | None) -> dict[str, Any]:
    """The operator's login secret and the HTTPS files, from the environment, ``[runtime]`` or the options."""
    rt = cfg.runtime
    password = os.environ.get("FLEET_DASHBOARD_PASSWORD") or rt.dashboard_password
    cert = certificate or (str(cfg.resolve(rt.dashboard_certificate)) if rt.dashboard_certificate else None)
    key = private_key or (str(cfg.resolve(rt.dashboard_private_key)) if rt.dashboard_private_key else None)
    return {"secret": password or secrets.token_urlsafe(18), "secret_is_token": not password,
            "certificate": Path(cert) if cert else None, "private_key": Path(key) if key else None}
