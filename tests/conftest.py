"""Shared fixtures. Tests run strict: rejected input raises (house style 8)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("FLEET_STRICT", "1")

REPO = Path(__file__).resolve().parent.parent
FIELD_CURVE = REPO / "configs" / "curves" / "field_lateral_range.csv"


def shared_data_dir() -> Path:
    """The field logs of the paper's trial: ``$FLEET_PAC_FIELD`` or ``../shared/data/pac_field``."""
    env = os.environ.get("FLEET_PAC_FIELD")
    return Path(env) if env else REPO.parent / "shared" / "data" / "pac_field"


@pytest.fixture(scope="session")
def pac_field() -> Path:
    d = shared_data_dir()
    if not (d / "adaptive_acomms_middle.csv").exists():
        pytest.fail(f"field data not found at {d}; set FLEET_PAC_FIELD")
    return d
