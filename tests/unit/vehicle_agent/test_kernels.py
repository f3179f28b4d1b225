"""The registry of the vehicle's compiled kernels and the cache report built from numba's own counters."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

from tests.conftest import REPO
from vehicle_agent.kernels import KERNEL_MODULES, dispatchers

_NJIT = re.compile(r"^\s*@(numba\.)?njit\b", re.M)


def test_every_module_with_a_kernel_is_registered() -> None:
    with_kernels = {f"vehicle_agent.{p.stem}" for p in (REPO / "vehicle_agent").rglob("*.py")
                    if _NJIT.search(p.read_text()) and p.parent == REPO / "vehicle_agent"}
    nested = [p for p in (REPO / "vehicle_agent").rglob("*.py")
              if p.parent != REPO / "vehicle_agent" and _NJIT.search(p.read_text())]
    assert set(KERNEL_MODULES) == with_kernels
    assert not nested, f"kernels outside the package's top level: {nested}"


def test_dispatchers_cover_every_module_and_are_cached() -> None:
    found = dispatchers()
    assert {name.rsplit(".", 1)[0] for name in found} == set(KERNEL_MODULES)
    # Each kernel is cached on disk: numba's cache has a path for it (None for a kernel without cache=True).
    assert all(d.stats.cache_path for d in found.values())


_REPORT = """
import json, sys
from vehicle_agent.kernels import cache_report
from vehicle_agent.pose2_kernels import wrap
wrap(4.0)
r = cache_report()
print(json.dumps({"kernels": r.kernels, "signatures": r.signatures, "from_cache": r.from_cache,
                  "compiled": r.compiled, "cache_dirs": list(r.cache_dirs)}))
"""


def _report(cache: Path) -> dict[str, Any]:
    run = subprocess.run([sys.executable, "-c", _REPORT], capture_output=True, text=True, timeout=300, cwd=REPO,
                         env={**os.environ, "NUMBA_CACHE_DIR": str(cache)})
    assert run.returncode == 0, run.stderr
    out: dict[str, Any] = json.loads(run.stdout.strip().splitlines()[-1])
    return out


def test_cache_report_tells_compiled_from_loaded(tmp_path: Path) -> None:
    cache = tmp_path / "nb"
    cold = _report(cache)
    assert cold["kernels"] >= 1 and cold["signatures"] >= 1
    assert cold["compiled"] >= 1 and cold["from_cache"] == 0, cold
    assert all(d.startswith(str(cache)) for d in cold["cache_dirs"]), cold
    warm = _report(cache)
    assert warm["compiled"] == 0 and warm["from_cache"] >= 1, warm
