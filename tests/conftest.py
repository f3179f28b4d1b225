"""Shared fixtures. Tests run strict: rejected input raises (house style 8)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("FLEET_STRICT", "1")

REPO = Path(__file__).resolve().parent.parent
FIELD_CURVE = REPO / "vehicle_agent" / "curves" / "field_lateral_range.csv"


PAC_FIELD = REPO / "tests" / "data" / "pac_field"
"""The field logs of the paper's trial that the tests replay, shipped with the tests (see its README)."""


@pytest.fixture(scope="session")
def pac_field() -> Path:
    if not (PAC_FIELD / "adaptive_acomms_middle.csv").exists():
        pytest.fail(f"field data not found at {PAC_FIELD}: the checkout is incomplete")
    return PAC_FIELD
