"""``[runtime]`` security: mutual TLS by default, "none" only by name (and warned), and one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fleet import process_kit
from fleet.certificate_authority import issue_fleet_credentials
from fleet.config import load_config
from fleet.credentials import CredentialError
from fleet.errors import ConfigError
from tests.conftest import REPO

TWO = REPO / "configs" / "two_vehicles.toml"
NONE = ['runtime.security="none"', 'runtime.router_listen="tcp/127.0.0.1:7447"']


def test_mutual_tls_is_the_default_and_every_shipped_config_uses_it() -> None:
    cfg = load_config(None)
    assert cfg.runtime.security == "mtls" and cfg.runtime.router_listen.startswith("tls/")
    assert cfg.runtime.operators == ("operator",) and cfg.runtime.console_operator == "operator"
    for f in sorted((REPO / "configs").glob("*.toml")):
        assert load_config(f).runtime.security == "mtls", f


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (['runtime.router_listen="tcp/127.0.0.1:7447"'],
         'runtime.router_listen must be a tls/HOST:PORT endpoint with security = "mtls" (or security = "none"'),
        (['runtime.security="none"'], 'runtime.router_listen must be a tcp/HOST:PORT endpoint with security = "none"'),
        (['runtime.security="off"'], "runtime.security must be one of 'mtls', 'none'"),
        (["runtime.operators=[]"], "runtime.operators must be at least one operator identity"),
        (['runtime.operators="alice"'], "runtime.operators must be a list"),
        (['runtime.operators=["a/b"]'], "runtime.operators must be identities of 1-64 letters"),
        (['runtime.dashboard_operator="bob"'], "runtime.dashboard_operator must be one of runtime.operators"),
        (['runtime.dashboard_certificate="d.pem"'], "runtime.dashboard_certificate must be given together"),
        (['runtime.operators=["sim"]'], "'sim' is a shoreside identity"),
        (['runtime.operators=["auv1"]'], "'auv1' names both a vehicle and an operator"),
    ],
)
def test_bad_security_settings_fail_with_one_line(overrides: list[str], needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(TWO, overrides)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_vehicle_cannot_be_named_like_a_shoreside_identity() -> None:
    with pytest.raises(ConfigError, match="'emulator' is a shoreside identity"):
        load_config(None, ['vehicles.emulator.workspace="50,-60:110,-60:110,-120:50,-120"'])


def test_none_must_be_asked_for_and_is_warned_once(capsys: pytest.CaptureFixture[str]) -> None:
    cfg = load_config(TWO, NONE)
    process_kit._warned_insecure = False
    assert process_kit.credentials_for(cfg, None, "auv1") is None
    assert process_kit.credentials_for(cfg, None, "auv2") is None
    out = capsys.readouterr().out
    assert out.count('warning: runtime.security = "none"') == 1


def test_a_process_with_mutual_tls_needs_its_own_credential(tmp_path: Path) -> None:
    cfg = load_config(TWO)
    with pytest.raises(CredentialError, match="auv1 needs its credential: give --credentials DIR"):
        process_kit.credentials_for(cfg, None, "auv1")
    issue_fleet_credentials(tmp_path, ["auv1", "emulator"])
    assert process_kit.credentials_for(cfg, str(tmp_path), "auv1").identity == "auv1"  # type: ignore[union-attr]
    with pytest.raises(CredentialError, match="does not exist"):
        process_kit.credentials_for(cfg, str(tmp_path), "auv2")
    # the config's own folder, relative to the config file
    rel = load_config(TWO, [f'runtime.credentials="{tmp_path}"'])
    assert process_kit.credentials_for(rel, None, "emulator").identity == "emulator"  # type: ignore[union-attr]


def test_the_router_endpoint_must_match_the_security() -> None:
    cfg = load_config(TWO)
    assert process_kit.router_endpoint(cfg, None) == "tls/127.0.0.1:7447"
    with pytest.raises(ConfigError, match=re.escape('must be tls/HOST:PORT with runtime.security = "mtls"')):
        process_kit.router_endpoint(cfg, "tcp/10.0.0.1:7447")
    with pytest.raises(ConfigError, match=re.escape('must be tcp/HOST:PORT with runtime.security = "none"')):
        process_kit.router_endpoint(load_config(TWO, NONE), "tls/10.0.0.1:7447")
