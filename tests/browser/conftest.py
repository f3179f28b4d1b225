"""Browser fixture: Debian's chromium driven by Python playwright (see ``dashboard_helpers``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from dashboard_helpers import CHROMIUM_ARGS, START_TIMEOUT_S, chromium_path, missing


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing("the Python playwright package (pip install -e '.[dev]')")
        raise
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, timeout=START_TIMEOUT_S * 1000)
        try:
            yield b
        finally:
            b.close()


