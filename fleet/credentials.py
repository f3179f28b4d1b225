"""One process's credential: the fleet CA's certificate, its own certificate and private key, checked.

A credentials folder (made by ``fleet keys init``, see :mod:`fleet.certificate_authority`) holds
``ca.pem`` and, per identity, ``<identity>.pem`` and ``<identity>.key``. A host needs only ``ca.pem`` and
the files of the identities it runs; ``ca.key`` stays with whoever issues certificates.

Zenoh reports a bad credential badly (measured with 1.10.2): a client's open fails after its whole
timeout with "Unable to connect", a peer retries forever in silence, and an encrypted key is simply "not
found". So :func:`load_credentials` checks everything before Zenoh is given the files, and says what is
wrong in one line: a missing file, a key that is encrypted or not the certificate's, a certificate not
issued by the fleet's CA, one that has expired or is not valid yet, or whose common name is not the
identity the process runs as.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Final

from fleet.errors import ConfigError

if TYPE_CHECKING:
    from cryptography import x509

__all__ = [
    "CA_CERTIFICATE",
    "CA_PRIVATE_KEY",
    "CredentialError",
    "Credentials",
    "certificate_file",
    "common_name",
    "load_credentials",
    "private_key_file",
]

CA_CERTIFICATE: Final = "ca.pem"
CA_PRIVATE_KEY: Final = "ca.key"


class CredentialError(ConfigError):
    """A credential is missing, unreadable, expired, or not the identity's (a usage error: exit status 2)."""


def certificate_file(folder: str | Path, identity: str) -> Path:
    return Path(folder) / f"{identity}.pem"


def private_key_file(folder: str | Path, identity: str) -> Path:
    return Path(folder) / f"{identity}.key"


@dataclass(frozen=True, kw_only=True, slots=True)
class Credentials:
    """The files one process presents and trusts (absolute paths, checked by :func:`load_credentials`).

    Attributes:
        identity: The certificate's common name (what the router's access control knows it as).
        ca_certificate: The fleet CA's certificate: verifies the other side of every link.
        certificate: This identity's certificate.
        private_key: Its private key (unencrypted PEM).
        not_after: When the certificate expires (UTC).
    """

    identity: str
    ca_certificate: Path
    certificate: Path
    private_key: Path
    not_after: dt.datetime


def common_name(cert: x509.Certificate) -> str | None:
    """The first common name of a certificate's subject, or None."""
    from cryptography.x509.oid import NameOID

    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else None


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise CredentialError(f"{what} {str(path)!r} does not exist (make it with `fleet keys init`)") from None
    except OSError as exc:
        raise CredentialError(f"cannot read {what} {str(path)!r}: {exc.strerror}") from exc


def _load_certificate(path: Path, what: str) -> x509.Certificate:
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(_read(path, what))
    except ValueError as exc:
        raise CredentialError(f"{what} {str(path)!r} is not a PEM certificate: {exc}") from exc


def _check_key(path: Path, cert: x509.Certificate) -> None:
    from cryptography.hazmat.primitives import serialization

    data = _read(path, "private key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except TypeError as exc:  # encrypted: Zenoh cannot read it
        raise CredentialError(f"private key {str(path)!r} is encrypted; Zenoh needs it unencrypted (mode 0600)") from exc
    except ValueError as exc:
        raise CredentialError(f"private key {str(path)!r} is not a PEM private key: {exc}") from exc
    if key.public_key() != cert.public_key():
        raise CredentialError(f"private key {str(path)!r} does not belong to its certificate")


def _check_issued(cert: x509.Certificate, ca: x509.Certificate, path: Path, ca_path: Path, now: dt.datetime) -> None:
    from cryptography.exceptions import InvalidSignature

    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise CredentialError(f"certificate {str(path)!r} was not issued by the fleet CA {str(ca_path)!r}") from exc
    for c, p in ((cert, path), (ca, ca_path)):
        if now < c.not_valid_before_utc:
            raise CredentialError(f"certificate {str(p)!r} is not valid before {c.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")
        if now > c.not_valid_after_utc:
            raise CredentialError(f"certificate {str(p)!r} expired on {c.not_valid_after_utc:%Y-%m-%d} (issue a new one)")


def load_credentials(folder: str | Path, identity: str, *, now: dt.datetime | None = None) -> Credentials:
    """``identity``'s credential in ``folder``, every file checked (see the module docstring).

    Raises:
        CredentialError: What is wrong, in one line.
    """
    if not str(folder):
        raise CredentialError("no credentials folder given")
    base = Path(folder).expanduser().resolve()
    if not base.is_dir():
        raise CredentialError(f"credentials folder {str(folder)!r} does not exist (make it with `fleet keys init`)")
    now = now or dt.datetime.now(dt.UTC)
    ca_path, cert_path, key_path = base / CA_CERTIFICATE, certificate_file(base, identity), private_key_file(base, identity)
    ca = _load_certificate(ca_path, "CA certificate")
    cert = _load_certificate(cert_path, f"{identity}'s certificate")
    cn = common_name(cert)
    if cn != identity:
        raise CredentialError(f"certificate {str(cert_path)!r} is for {cn!r}, not {identity!r}")
    _check_issued(cert, ca, cert_path, ca_path, now)
    _check_key(key_path, cert)
    return Credentials(identity=identity, ca_certificate=ca_path, certificate=cert_path, private_key=key_path,
                       not_after=cert.not_valid_after_utc)
