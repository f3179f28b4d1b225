"""``fleet keys init|issue|show``: the fleet's certificate authority and one certificate per identity.

::

    fleet keys init --config fleet.toml --out keys/ [--host topside.local --host 10.0.0.1]
    fleet keys issue auv3 --out keys/ [--host ...]     # a new or replacement certificate, same CA
    fleet keys show keys/

``init`` makes a new CA (``ca.pem``, ``ca.key``) and one certificate and key per identity of the config:
each vehicle, the shoreside processes (``emulator``, ``sim``, ``dashboard``, ``recorder``) and each of
``runtime.operators``. ``--host`` adds a host name or address to every certificate's subject alternative
names (the router's must name every address the others dial: ``tls/10.0.0.1:7447`` needs
``--host 10.0.0.1``; ``localhost`` and ``127.0.0.1`` are always there). It refuses to replace an existing
CA without ``--force``: a new CA invalidates every certificate already handed out. Copy ``ca.pem`` and an
identity's two files to the host that runs it; keep ``ca.key`` where certificates are issued.
How to revoke one: docs/security.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from fleet.certificate_authority import CertificateAuthority, IssueSettings, issue_fleet_credentials
from fleet.config import load_config
from fleet.credentials import CA_CERTIFICATE, CA_PRIVATE_KEY, CredentialError, common_name, load_credentials
from fleet.errors import ConfigError
from fleet.identities import fleet_identities

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet keys", description="The fleet's certificate authority and certificates.")
    sub = p.add_subparsers(dest="action", required=True)
    i = sub.add_parser("init", help="a new CA and one certificate per identity of a config")
    i.add_argument("--config", default=os.environ.get("FLEET_CONFIG"), help="mission TOML file (env FLEET_CONFIG)")
    i.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    i.add_argument("--force", action="store_true", help="replace an existing CA (every old certificate stops working)")
    n = sub.add_parser("issue", help="a new or replacement certificate for one identity, from the CA in --out")
    n.add_argument("identity", help="the certificate's common name (a vehicle, a shoreside process, an operator)")
    for s in (i, n):
        s.add_argument("--out", required=True, help="the credentials folder")
        s.add_argument("--host", action="append", default=[], help="a host name or address the identity is reached by")
        s.add_argument("--days", type=int, default=825, help="validity of the certificates, days (default 825)")
    w = sub.add_parser("show", help="every certificate in a credentials folder: identity, expiry, issuer")
    w.add_argument("folder")
    return p


def _show(folder: Path) -> int:
    from cryptography import x509

    bad = 0
    for pem in sorted(folder.glob("*.pem")):
        if pem.name == CA_CERTIFICATE:
            continue
        name = pem.stem
        try:
            cn = common_name(x509.load_pem_x509_certificate(pem.read_bytes()))
            c = load_credentials(folder, name)
            left = (c.not_after - dt.datetime.now(dt.UTC)).days
            print(f"{name}: CN {cn}, valid until {c.not_after:%Y-%m-%d} ({left} days), issued by this fleet's CA")
        except (CredentialError, ValueError, OSError) as exc:
            bad += 1
            print(f"{name}: NOT USABLE: {exc}")
    return 1 if bad else 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.action == "show":
        return _show(Path(args.folder))
    settings = IssueSettings(hosts=tuple(args.host), days=args.days)
    out = Path(args.out)
    if args.action == "issue":
        path = CertificateAuthority.load(out).issue_into(out, args.identity, settings)
        print(f"issued {args.identity}: {path} and {path.with_suffix('.key')}")
        return 0
    if not args.config:
        raise ConfigError("fleet keys init needs --config FILE (or FLEET_CONFIG): its vehicles and operators")
    cfg = load_config(args.config, args.set)
    names = [i.name for i in fleet_identities(cfg.vehicles, cfg.runtime.operators)]
    paths = issue_fleet_credentials(out, names, settings, force=args.force)
    print(f"certificate authority: {out / CA_CERTIFICATE} (its key {out / CA_PRIVATE_KEY}: keep it off the vehicles)")
    for name, path in zip(names, paths, strict=True):
        print(f"{name}: {path} and {path.with_suffix('.key')}")
    if cfg.runtime.security == "none":
        print('note: this config has runtime.security = "none": its processes will not use these', file=sys.stderr)
    return 0
