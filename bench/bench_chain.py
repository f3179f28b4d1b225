"""The smoother's chain solver against another revision's, alternated on the same problems.

``python -m bench.bench_chain [--baseline REV] [--window W]`` runs ``bench.bench_smoother``'s window of ``W``
poses (a fix every 10 keyframes, the window held at W) and keeps the chain problems its last global updates
solved; then it solves each of them with this tree's ``chain_solve`` and with the one of ``REV`` (its
``vehicle_agent/chain_solver.py`` loaded from a detached ``git worktree`` under ``bench/out/``, beside this
tree's other modules), one after the other, several times, so that both see the same load. It checks that
both give the same poses and marginals bit for bit, prints the median time of each and writes
``bench/out/chain.json``. A kernel-level comparison: the smoother rows of ``bench.before_after`` include the
Python around it and move more with the machine's load.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench import bench_smoother  # noqa: E402
from bench.before_after import _git, baseline_tree  # noqa: E402
from bench.common import machine_info  # noqa: E402
from vehicle_agent import chain_solver, smoother  # noqa: E402

OUT = _ROOT / "bench" / "out" / "chain.json"
DEFAULT_BASELINE = "1db3b70"  # before a trial point's normal equations were kept


def _problems(window: int, keep: int) -> list[tuple[Any, ...]]:
    """The arguments of the last ``keep`` chain solves of bench_smoother's run at ``window`` poses."""
    seen: list[tuple[Any, ...]] = []
    solve = smoother.chain_solve

    def record(*args: Any) -> int:
        seen.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        return int(solve(*args))

    smoother.chain_solve = record  # type: ignore[assignment]
    try:
        bench_smoother._run(window, np.random.default_rng(1))
    finally:
        smoother.chain_solve = solve  # type: ignore[assignment]
    return seen[-keep:]


def _solve(fn: Any, args: tuple[Any, ...]) -> tuple[float, int, np.ndarray, np.ndarray]:
    a = list(args)
    a[0], a[11] = args[0].copy(), args[11].copy()  # x (solved in place) and covs (written)
    t = time.perf_counter()
    its = fn(*a)
    return time.perf_counter() - t, int(its), a[0], a[11]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision of the old solver (default %(default)s)")
    p.add_argument("--window", type=int, default=3000)
    p.add_argument("--problems", type=int, default=10)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    tree = baseline_tree(args.baseline)
    spec = importlib.util.spec_from_file_location("chain_solver_baseline", tree / "vehicle_agent" / "chain_solver.py")
    assert spec is not None and spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    problems = _problems(args.window, args.problems)
    same = True
    for prob in problems:  # the first solve of each also compiles nothing: both load from numba's cache
        _, it_o, x_o, c_o = _solve(old.chain_solve, prob)
        _, it_n, x_n, c_n = _solve(chain_solver.chain_solve, prob)
        same &= it_o == it_n and bool(np.array_equal(x_o, x_n)) and bool(np.array_equal(c_o, c_n))
    t_old: list[float] = []
    t_new: list[float] = []
    for _ in range(args.repeats):
        for prob in problems:
            t_old.append(_solve(old.chain_solve, prob)[0])
            t_new.append(_solve(chain_solver.chain_solve, prob)[0])
    med_o, med_n = float(np.median(t_old)) * 1e3, float(np.median(t_new)) * 1e3
    m = int(problems[-1][1])
    print(f"chain solve, {m} poses, {len(problems)} problems x {args.repeats}: before ({args.baseline}) {med_o:.2f} ms, "
          f"after {med_n:.2f} ms, x{med_o / med_n:.2f}; same poses and marginals bit for bit: {same}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({
        "machine": machine_info(), "baseline": {"rev": args.baseline, "commit": _git("rev-parse", args.baseline)},
        "after": {"commit": _git("rev-parse", "HEAD")}, "window_poses": m, "problems": len(problems),
        "repeats": args.repeats, "before_median_ms": med_o, "after_median_ms": med_n, "bit_identical": same,
    }, indent=2) + "\n")
    print(f"wrote {OUT}")
    if not same:
        raise SystemExit("the two solvers disagree")


if __name__ == "__main__":
    main()
