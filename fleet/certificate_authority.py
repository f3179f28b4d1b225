"""The fleet's certificate authority: one self-signed CA and one certificate per identity (``cryptography``).

Measured with eclipse-zenoh 1.10.2 (rustls): a leaf used both to connect and to listen needs the extended
key usages serverAuth and clientAuth; the router's leaf needs a subject alternative name for every host
name or IP address the others dial (``tls/10.0.0.1:7447`` needs ``IP:10.0.0.1``); private keys must be
unencrypted PEM (Zenoh reads no passphrase). So every leaf here has EKU serverAuth + clientAuth, SANs
``DNS:localhost``, ``IP:127.0.0.1`` and the ``hosts`` asked for, an EC P-256 key in PKCS#8 PEM, and
``CN=<identity>``, the name the router's access-control policy knows it by.

The folder layout (:mod:`fleet.credentials` reads it)::

    ca.pem              the fleet's CA certificate (every host needs it)
    ca.key              the CA's private key (keep it off the vehicles: it issues identities)
    <identity>.pem      one identity's certificate
    <identity>.key      its private key (mode 0600)
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Final

from fleet.credentials import (
    CA_CERTIFICATE,
    CA_PRIVATE_KEY,
    CredentialError,
    certificate_file,
    private_key_file,
)
from fleet.keys import validate_name

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric.ec import EllipticCurvePrivateKey

__all__ = ["DEFAULT_HOSTS", "CertificateAuthority", "IssueSettings", "issue_fleet_credentials"]

DEFAULT_HOSTS: Final[tuple[str, ...]] = ("localhost", "127.0.0.1")
"""Subject alternative names every leaf carries (a fleet on one machine dials the router there)."""
_ORGANISATION: Final = "seabed-fleet"


@dataclass(frozen=True, kw_only=True)
class IssueSettings:
    """How a leaf certificate is made.

    Attributes:
        hosts: Host names and IP addresses (besides :data:`DEFAULT_HOSTS`) the identity is reached by:
            the router's, for ``tls/HOST:PORT``; the dashboard's, for HTTPS.
        days: Validity from now, days.
    """

    hosts: Sequence[str] = ()
    days: int = 825


def _name(cn: str) -> x509.Name:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, _ORGANISATION),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for h in dict.fromkeys([*DEFAULT_HOSTS, *hosts]):  # in order, once each
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not h or any(c.isspace() or c in "/:*" for c in h):
                raise CredentialError(f"--host {h!r} must be a host name or an IP address") from None
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _write(path: Path, data: bytes, *, secret: bool) -> None:
    """Write ``data`` to ``path``; a secret is created with mode 0600 (never world-readable, even briefly)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


class CertificateAuthority:
    """The fleet's CA: issues one certificate per identity. Create it once, keep ``ca.key`` safe.

    Args:
        key: The CA's private key.
        certificate: Its self-signed certificate.
    """

    def __init__(self, key: EllipticCurvePrivateKey, certificate: x509.Certificate) -> None:
        self.key = key
        self.certificate = certificate

    @classmethod
    def create(cls, name: str = "seabed-fleet CA", *, days: int = 3650) -> CertificateAuthority:
        """A new CA (EC P-256, may sign leaves only: path length 0)."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        usage = x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                              data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                              encipher_only=False, decipher_only=False)
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(name)).issuer_name(_name(name)).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256())
        )
        return cls(key, cert)

    @classmethod
    def load(cls, folder: str | Path) -> CertificateAuthority:
        """The CA saved in ``folder`` (``ca.pem`` and ``ca.key``).

        Raises:
            CredentialError: Either file is missing or unreadable, or they do not belong together.
        """
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ec

        folder = Path(folder)
        try:
            cert = x509.load_pem_x509_certificate((folder / CA_CERTIFICATE).read_bytes())
            key = serialization.load_pem_private_key((folder / CA_PRIVATE_KEY).read_bytes(), password=None)
        except (OSError, ValueError, TypeError) as exc:
            raise CredentialError(f"no usable certificate authority in {str(folder)!r} (ca.pem and ca.key): {exc}") from exc
        if not isinstance(key, ec.EllipticCurvePrivateKey) or key.public_key() != cert.public_key():
            raise CredentialError(f"{str(folder / CA_PRIVATE_KEY)!r} is not the key of {str(folder / CA_CERTIFICATE)!r}")
        return cls(key, cert)

    def save(self, folder: str | Path) -> None:
        """Write ``ca.pem`` and ``ca.key`` (0600) into ``folder`` (created)."""
        from cryptography.hazmat.primitives import serialization

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        _write(folder / CA_CERTIFICATE, self.certificate.public_bytes(serialization.Encoding.PEM), secret=False)
        _write(folder / CA_PRIVATE_KEY, self.key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()), secret=True)

    def issue(self, identity: str, settings: IssueSettings = IssueSettings()) -> tuple[bytes, bytes]:
        """A new leaf for ``identity``: ``(certificate PEM, private key PEM)``.

        Raises:
            CredentialError: ``identity`` is not a valid name, or a host is not a name or address.
        """
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID

        try:
            validate_name(identity, "identity")
        except ValueError as exc:
            raise CredentialError(str(exc)) from exc
        if not 1 <= settings.days <= 3650:
            raise CredentialError(f"a certificate's validity must be 1-3650 days, got {settings.days}")
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        usage = x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                              data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                              encipher_only=False, decipher_only=False)
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(identity)).issuer_name(self.certificate.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=settings.days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(usage, critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(_san(settings.hosts), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(self.key.public_key()), critical=False)
            .sign(self.key, hashes.SHA256())
        )
        key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
        return cert.public_bytes(serialization.Encoding.PEM), key_pem

    def issue_into(self, folder: str | Path, identity: str, settings: IssueSettings = IssueSettings()) -> Path:
        """Issue ``identity``'s leaf into ``folder`` (``<identity>.pem``, ``<identity>.key`` 0600), replacing
        any older one; the certificate's path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        cert_pem, key_pem = self.issue(identity, settings)
        _write(private_key_file(folder, identity), key_pem, secret=True)
        _write(certificate_file(folder, identity), cert_pem, secret=False)
        return certificate_file(folder, identity)


def issue_fleet_credentials(
    folder: str | Path, identities: Sequence[str], settings: IssueSettings = IssueSettings(), *, force: bool = False
) -> list[Path]:
    """A new CA in ``folder`` and one certificate per identity; the certificates' paths.

    Raises:
        CredentialError: ``folder`` already has a CA and ``force`` is not set (a new CA invalidates every
            certificate the old one issued).
    """
    folder = Path(folder)
    if (folder / CA_PRIVATE_KEY).exists() and not force:
        raise CredentialError(
            f"{str(folder)!r} already has a certificate authority; a new one invalidates every certificate it "
            "issued: give --force to replace it, or `fleet keys issue` to add one identity"
        )
    ca = CertificateAuthority.create()
    ca.save(folder)
    return [ca.issue_into(folder, name, settings) for name in identities]
