"""Run every benchmark in turn: ``python -m bench.run_all``."""

from __future__ import annotations

import runpy

for name in (
    "bench.bench_coverage",
    "bench.bench_smoother",
    "bench.bench_channel",
    "bench.bench_codec",
    "bench.bench_dashboard",
    "bench.bench_runtime",
    "bench.bench_fleet",
    "bench.bench_planner",
    "bench.bench_journal",
):
    print(f"==> {name}")
    runpy.run_module(name, run_name="__main__")
