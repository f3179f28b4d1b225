"""What a cold kernel cache costs an agent, and what ``fleet compile`` buys.

For each config, in a fresh numba cache (``NUMBA_CACHE_DIR`` in a temporary folder), each step a fresh
interpreter:

* **agent start, cold**: what an agent's process does up to its first guidance on a fresh install: import
  the core (kernels with explicit signatures compile or load at import) and start the first vehicle's
  :class:`~vehicle_agent.runtime.journaled_core.JournaledCore` (its first plan; lazily compiled kernels);
* **fleet compile, cold**: ``fleet compile CONFIG`` into another fresh cache, wall time of the process;
* **agent start, warm**: the agent's start again, on the cache ``fleet compile`` filled;
* **fleet compile, warm**: ``fleet compile`` again (what ``fleet up`` pays on a warm machine).

Run from the repository root: ``python -m bench.bench_compile [--configs two_vehicles paper_table1]``.
Prints a table and writes ``bench/out/compile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.common import machine_info  # noqa: E402

OUT = _ROOT / "bench" / "out" / "compile.json"

_AGENT_START = """
import json, sys, time
t0 = time.perf_counter()
from fleet.config import load_config
from vehicle_agent.reading_model import SingleReadingModel
from vehicle_agent.runtime.journaled_core import JournaledCore
from vehicle_agent.kernels import cache_report
cfg = load_config(sys.argv[1])
name = next(iter(cfg.vehicles))
t1 = time.perf_counter()
core = JournaledCore(name, cfg, SingleReadingModel.from_config(cfg), journal=None)
core.open(first_seq=0, epoch_wall_s=None)
core.start(0.0)
t2 = time.perf_counter()
k = cache_report()
print(json.dumps({"import_s": t1 - t0, "start_s": t2 - t1, "from_cache": k.from_cache, "compiled": k.compiled}))
"""

_LINE = re.compile(r"kernels: (\d+) signatures of (\d+) kernels ready in [0-9.]+ s \((\d+) from the cache, (\d+) compiled")


def _env(cache: Path) -> dict[str, str]:
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONUNBUFFERED": "1"}


def agent_start(config: Path, cache: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", _AGENT_START, str(config)], capture_output=True, text=True,
                         cwd=_ROOT, env=_env(cache), timeout=900, check=True)
    out: dict[str, Any] = json.loads(run.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t0
    return out


def fleet_compile(config: Path, cache: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "commands.cli", "compile", str(config)], capture_output=True,
                         text=True, cwd=_ROOT, env=_env(cache), timeout=900, check=True)
    wall = time.perf_counter() - t0
    m = _LINE.search(run.stdout)
    if m is None:
        raise RuntimeError(f"fleet compile printed no kernels line: {run.stdout[-500:]}")
    return {"process_s": wall, "signatures": int(m[1]), "kernels": int(m[2]), "from_cache": int(m[3]),
            "compiled": int(m[4])}


def measure(config: Path) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a", Path(tmp) / "b"
        return {
            "agent_start_cold": agent_start(config, a),
            "compile_cold": fleet_compile(config, b),
            "agent_start_warm": agent_start(config, b),
            "compile_warm": fleet_compile(config, b),
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", nargs="+", default=["two_vehicles", "paper_table1"])
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    rows = {}
    print(f"{'config':<16} {'step':<20} {'process s':>9} {'import s':>8} {'start s':>7} {'cached':>6} {'compiled':>8}")
    for name in args.configs:
        r = measure(_ROOT / "configs" / f"{name}.toml")
        rows[name] = r
        for step, v in r.items():
            print(f"{name:<16} {step:<20} {v['process_s']:9.1f} {v.get('import_s', float('nan')):8.1f} "
                  f"{v.get('start_s', float('nan')):7.1f} {v['from_cache']:6d} {v['compiled']:8d}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine_info(), "configs": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
