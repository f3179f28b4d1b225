"""``fleet compile``: the warm-up gives every kernel signature a mission calls, so no agent compiles late.

Each check runs in a fresh interpreter, where no kernel has a signature yet: the warm-up (the mission's
first minutes in process), then the whole mission; the mission must not add a signature to any kernel.
A signature the warm-up missed (a kernel first called late, or an array in another memory order) would be
compiled by a live agent in the middle of its survey.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO
from tests.integration.fleet_processes import SMALL_ONE, SMALL_TWO, env, fleet_argv, with_sets

_SMALL_TABLE1 = [
    'vehicles.auv1.workspace="-10,-60:50,-60:50,-120:-10,-120"',
    'vehicles.auv2.workspace="50,-60:110,-60:110,-120:50,-120"',
    "planner.turn_margin_m=15.0",
]
_CASES = {
    "single_auv": SMALL_ONE,
    "single_auv_mud": SMALL_ONE,
    "two_vehicles": SMALL_TWO,
    "two_vehicles_mavlink": SMALL_TWO,
    "paper_table1": _SMALL_TABLE1,
}

_SCRIPT = """
import json, sys
from fleet.config import load_config
from simulation.runner import run_fleet
from simulation.warmup import compile_kernels
from vehicle_agent.kernels import dispatchers

cfg = load_config(sys.argv[1], sys.argv[2:])
warm = compile_kernels(cfg)
before = {n: set(d.signatures) for n, d in dispatchers().items()}
run = run_fleet(cfg)
new = {n: [str(s) for s in set(d.signatures) - before[n]] for n, d in dispatchers().items()}
print(json.dumps({"signatures": warm.cache.signatures, "new": {n: s for n, s in new.items() if s}, "t_s": run.t_s}))
"""


def test_every_config_has_a_case() -> None:
    assert set(_CASES) == {p.stem for p in (REPO / "configs").glob("*.toml")}


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", sorted(_CASES))
def test_a_whole_mission_needs_no_kernel_the_warm_up_did_not_compile(name: str) -> None:
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, str(REPO / "configs" / f"{name}.toml"), *_CASES[name]],
                          capture_output=True, text=True, timeout=280, cwd=REPO, env=env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["signatures"] > 0
    assert out["t_s"] > 300  # the mission went on past the warm-up's end
    assert out["new"] == {}, out["new"]


def test_fleet_compile_prints_what_it_did() -> None:
    proc = subprocess.run(fleet_argv("compile", str(REPO / "configs" / "single_auv.toml"), "--mission-s", "60",
                                     *with_sets(SMALL_ONE)),
                          capture_output=True, text=True, timeout=300, cwd=REPO, env=env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [x for x in proc.stdout.splitlines() if " kernels: " in x]
    assert len(lines) == 1 and "signatures of" in lines[0] and "from the cache" in lines[0], proc.stdout


@pytest.mark.parametrize(("args", "expected"), [
    (["no_such.toml"], "error: "),
    ([str(REPO / "configs" / "single_auv.toml"), "--mission-s", "0"], "error: --mission-s must be in"),
    ([str(REPO / "configs" / "single_auv.toml"), "--set", "mission.max_duration_s=-3"], "error: "),
])
def test_fleet_compile_bad_input_is_one_line(args: list[str], expected: str) -> None:
    proc = subprocess.run(fleet_argv("compile", *args), capture_output=True, text=True, timeout=120, cwd=REPO, env=env())
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(expected), proc.stderr
