"""The fleet's certificate authority and credentials: what Zenoh needs, and every way a credential is refused."""

from __future__ import annotations

import datetime as dt
import ipaddress
import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from fleet.certificate_authority import CertificateAuthority, IssueSettings, issue_fleet_credentials
from fleet.credentials import CredentialError, common_name, load_credentials
from fleet.identities import fleet_identities

NAMES = [i.name for i in fleet_identities(["auv1", "auv2"], ["operator"])]


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("creds")
    issue_fleet_credentials(folder, NAMES, IssueSettings(hosts=("10.0.0.1", "topside.local")))
    return folder


def test_every_identity_of_the_fleet_gets_a_usable_credential(fleet_dir: Path) -> None:
    assert NAMES == ["auv1", "auv2", "emulator", "sim", "dashboard", "recorder", "operator"]
    for name in NAMES:
        c = load_credentials(fleet_dir, name)
        assert c.identity == name and c.certificate.name == f"{name}.pem" and c.private_key.name == f"{name}.key"
        assert c.ca_certificate == (fleet_dir / "ca.pem").resolve()
        assert stat.S_IMODE(c.private_key.stat().st_mode) == 0o600


def test_a_leaf_has_what_zenoh_needs_to_listen_and_to_connect(fleet_dir: Path) -> None:
    cert = x509.load_pem_x509_certificate((fleet_dir / "emulator.pem").read_bytes())
    assert common_name(cert) == "emulator"
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "topside.local"}
    assert set(san.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"),
                                                            ipaddress.ip_address("10.0.0.1")}
    assert cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False
    ca = x509.load_pem_x509_certificate((fleet_dir / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True
    key = serialization.load_pem_private_key((fleet_dir / "emulator.key").read_bytes(), password=None)
    assert (fleet_dir / "emulator.key").read_bytes().startswith(b"-----BEGIN PRIVATE KEY-----")  # PKCS#8
    assert key.public_key() == cert.public_key()


def test_a_second_init_does_not_silently_replace_the_authority(fleet_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(CredentialError, match="already has a certificate authority"):
        issue_fleet_credentials(fleet_dir, ["auv1"])
    other = shutil.copytree(fleet_dir, tmp_path / "copy")
    old = (other / "ca.pem").read_bytes()
    issue_fleet_credentials(other, ["auv1"], force=True)
    assert (other / "ca.pem").read_bytes() != old


def test_issue_adds_an_identity_from_the_saved_authority(fleet_dir: Path, tmp_path: Path) -> None:
    folder = shutil.copytree(fleet_dir, tmp_path / "copy")
    CertificateAuthority.load(folder).issue_into(folder, "auv3")
    assert load_credentials(folder, "auv3").identity == "auv3"


def _copy(fleet_dir: Path, tmp_path: Path) -> Path:
    return shutil.copytree(fleet_dir, tmp_path / "c")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("no_folder", "does not exist"),
        ("no_cert", "does not exist"),
        ("no_key", "does not exist"),
        ("other_ca", "was not issued by the fleet CA"),
        ("wrong_name", "is for 'auv1', not 'auv2'"),
        ("wrong_key", "does not belong to its certificate"),
        ("encrypted_key", "is encrypted"),
        ("garbage_cert", "is not a PEM certificate"),
        ("garbage_key", "is not a PEM private key"),
    ],
)
def test_a_bad_credential_is_refused_in_one_line(fleet_dir: Path, tmp_path: Path, damage: str, message: str) -> None:
    folder = _copy(fleet_dir, tmp_path)
    if damage == "no_folder":
        folder = tmp_path / "nowhere"
    elif damage == "no_cert":
        (folder / "auv2.pem").unlink()
    elif damage == "no_key":
        (folder / "auv2.key").unlink()
    elif damage == "other_ca":
        CertificateAuthority.create().issue_into(folder, "auv2")
    elif damage == "wrong_name":
        shutil.copy(folder / "auv1.pem", folder / "auv2.pem")
        shutil.copy(folder / "auv1.key", folder / "auv2.key")
    elif damage == "wrong_key":
        shutil.copy(folder / "auv1.key", folder / "auv2.key")
    elif damage == "encrypted_key":
        key = serialization.load_pem_private_key((folder / "auv2.key").read_bytes(), password=None)
        (folder / "auv2.key").write_bytes(key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.BestAvailableEncryption(b"pw")))
    elif damage == "garbage_cert":
        (folder / "auv2.pem").write_bytes(b"not a certificate")
    elif damage == "garbage_key":
        (folder / "auv2.key").write_bytes(b"not a key")
    with pytest.raises(CredentialError, match=message) as err:
        load_credentials(folder, "auv2")
    assert "\n" not in str(err.value)


def test_an_expired_or_not_yet_valid_certificate_is_refused(fleet_dir: Path) -> None:
    now = dt.datetime.now(dt.UTC)
    with pytest.raises(CredentialError, match="expired"):
        load_credentials(fleet_dir, "auv1", now=now + dt.timedelta(days=900))
    with pytest.raises(CredentialError, match="not valid before"):
        load_credentials(fleet_dir, "auv1", now=now - dt.timedelta(days=1))


@pytest.mark.parametrize("host", ["", "a b", "tls/10.0.0.1:7447", "*.fleet"])
def test_a_bad_host_is_refused(host: str) -> None:
    with pytest.raises(CredentialError, match="host name or an IP address"):
        CertificateAuthority.create().issue("auv1", IssueSettings(hosts=(host,)))


@pytest.mark.parametrize("name", ["", "a/b", "*", "x" * 65])
def test_an_identity_must_be_a_name(name: str) -> None:
    with pytest.raises(CredentialError):
        CertificateAuthority.create().issue(name)
