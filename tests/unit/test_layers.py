"""The floors point one way: no room imports a room above it, and the pure core loads no I/O library.

The rooms, bottom to top (a module may import its own room and any room below it, never one above, nor a
room beside it on the same floor unless listed):

    0  fleet (with fleet.wire, fleet.transport, fleet.mavlink)   shared ground
    1  vehicle_agent (its top-level modules), channel_emulator     the pure core
    2  vehicle_agent.drivers, channel_emulator.runtime, shoreside  adapters and processes
    3  vehicle_agent.runtime                                       the agent process (over its drivers)
    4  simulation                                                  simulated vehicles and missions
    5  commands                                                    the command line

Imports are read from the source (every ``import`` and ``from ... import``, inside functions too), so a
lazy import counts as much as one at the top.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

PACKAGES = ("fleet", "vehicle_agent", "channel_emulator", "shoreside", "simulation", "commands")
ROOMS: tuple[tuple[str, int], ...] = (  # most specific first
    ("vehicle_agent.drivers", 2),
    ("vehicle_agent.runtime", 3),
    ("channel_emulator.runtime", 2),
    ("vehicle_agent", 1),
    ("channel_emulator", 1),
    ("shoreside", 2),
    ("simulation", 4),
    ("commands", 5),
    ("fleet", 0),
)
PURE_CORE = ("vehicle_agent.coverage_map", "vehicle_agent.planner", "vehicle_agent.smoother",
             "channel_emulator.channel_model")
IO_LIBRARIES = ("zenoh", "viser", "pymavlink", "msgpack")


def room(module: str) -> tuple[str, int]:
    for name, floor in ROOMS:
        if module == name or module.startswith(name + "."):
            return name, floor
    raise AssertionError(f"{module} is in no room")


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            rel = p.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = p
    return out


def imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def arrows_against_the_floors(mods: dict[str, Path]) -> list[str]:
    bad = []
    for mod, path in mods.items():
        src_room, src_floor = room(mod)
        for target in sorted(imports(path)):
            dst_room, dst_floor = room(target)
            if dst_room == src_room:
                continue
            if dst_floor >= src_floor:
                bad.append(f"{mod} (floor {src_floor}) imports {target} (floor {dst_floor})")
    return bad


def test_every_module_is_in_a_room() -> None:
    mods = modules()
    assert len(mods) > 80
    for mod in mods:
        room(mod)


def test_no_room_imports_a_room_above_or_beside_it() -> None:
    assert arrows_against_the_floors(modules()) == []


def test_the_floor_check_catches_an_arrow_upwards(tmp_path: Path) -> None:
    """The check itself can fail: a core module that imports the runner is reported."""
    bad = tmp_path / "coverage_map.py"
    bad.write_text("from simulation.runner import run_fleet\nimport fleet.config\n")
    report = arrows_against_the_floors({"vehicle_agent.coverage_map": bad})
    assert report == ["vehicle_agent.coverage_map (floor 1) imports simulation.runner (floor 4)"]


def _loaded_after_import(module: str) -> tuple[list[str], list[str]]:
    code = (
        "import os, sys, importlib\n"
        "before = dict(os.environ)\n"
        f"importlib.import_module({module!r})\n"
        f"print([m for m in {IO_LIBRARIES!r} if m in sys.modules])\n"
        "print(sorted(k for k in os.environ if before.get(k) != os.environ[k]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    loaded, env = proc.stdout.strip().splitlines()
    return ast.literal_eval(loaded), ast.literal_eval(env)


@pytest.mark.parametrize("module", PURE_CORE)
def test_the_pure_core_loads_no_io_library_and_sets_no_environment(module: str) -> None:
    loaded, env = _loaded_after_import(module)
    assert loaded == [], f"importing {module} loads {loaded}"
    assert env == [], f"importing {module} sets {env}"


def test_the_purity_check_catches_an_io_import() -> None:
    """The check itself can fail: the MAVLink codec (an adapter) loads pymavlink."""
    loaded, _ = _loaded_after_import("fleet.mavlink.codec")
    assert "pymavlink" in loaded


def test_no_function_in_the_packages_is_over_80_lines() -> None:
    long = []
    for mod, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1 if node.end_lineno else 0
                if n > 80:
                    long.append(f"{mod}.{node.name}: {n} lines")
    assert long == []
