"""The speed goals of the engine, before and after, measured in one run on one machine.

``python -m bench.before_after [--baseline REV]`` checks the old code out beside the new one (a detached
``git worktree`` of ``REV`` under ``bench/out/``, default :data:`DEFAULT_BASELINE`, the code before the
speed work) and measures every row of the goal table against both trees, old then new row by row, so the
two columns share the machine's load:

* coverage update throughput at 64 (and 128) levels: a straight 3 km pass, cell-updates per second; the
  new code records the pass as one run (``record_segments``), the old one has only the per-segment call;
  the per-segment figure of the new code is kept too;
* the build time and peak traced memory of a fully surveyed 2 km x 2 km map at 1 m cells;
* the last global update of an 8 h mission with the adaptive window (solve + coverage recompute);
* the smoother's global update at 300-, 1000- and 3000-pose windows (median and p99);
* the in-process runner with cooperation, N = 2 / 4 / 8, simulated s per wall s;
* the distributed runtime (``fleet up``, every piece its own process): the highest time scale with under
  1 % late setpoints at N = 2 / 4 / 8, over the scales measured;
* the two-vehicle mission in process with every packet lost: its slowest fleet step, its largest window,
  its surfacings.

Each row is the benchmark function of that name in the tree's own ``bench/`` (``bench_coverage``,
``bench_smoother``, ``bench_fleet``, ``bench_runtime``: the old tree's copies differ only in the modules
they import), run by the same interpreter with the tree first on ``PYTHONPATH`` (the old code runs with
today's dependencies, a subset of them); ``--baseline-python`` names another interpreter for the old tree.
Each tree is measured in a fresh process per group of rows.

Prints one table with both columns and writes ``bench/out/before_after.json`` (both trees' raw figures,
the load average around each group), ``bench/out/coverage.json`` and ``bench/out/smoother.json`` (the new
code's figures, in the fields of ``bench.bench_coverage`` and ``bench.bench_smoother``).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
OUT = _ROOT / "bench" / "out"
DEFAULT_BASELINE = "50e4cc9"
GROUPS = ("coverage", "smoother", "fleet", "loss", "runtime")
TEAMS = (2, 4, 8)
# Scales per team for the distributed rows: the goal (40x, 20x, 10x) and the steps below it.
RUNTIME_SCALES: dict[int, tuple[float, ...]] = {2: (10.0, 20.0, 40.0), 4: (10.0, 20.0), 8: (5.0, 10.0)}
RUNTIME_DURATION_S = 300.0
# Mission start after launch per team, as bench_runtime.start_delay_s gives it (the old tree's bench_runtime
# has one 6 s for every team: eight agents starting at once on two cores take longer, and a team not started
# by its epoch counts its first keyframes late). The same for both trees.
RUNTIME_START_DELAY_S: dict[int, float] = {2: 6.0, 4: 11.0, 8: 21.0}
_MARK = "@@before_after@@ "


# ------------------------------------------------------------------------------- probe (in the tree)


def _probe_coverage() -> dict[str, Any]:
    from bench import bench_coverage as bc

    return {"throughput": [bc.throughput(k) for k in (64, 128)], "memory": bc.map_memory(),
            "recompute": [bc.recompute(8.0, False)]}


def _probe_smoother() -> dict[str, Any]:
    import numpy as np

    from bench import bench_smoother as bs

    rng = np.random.default_rng(1)  # the three windows in order from one generator, as bench_smoother runs them
    return {"rows": [bs._run(w, rng) for w in bs.WINDOWS], "step_keyframes_between_fixes": bs.STEP}


def _probe_fleet() -> dict[str, Any]:
    from bench import bench_fleet as bf

    return {"rows": [bf.run(n, True) for n in TEAMS], "duration_s": bf.DURATION_S}


def loss_mission(fleet_run: Any, root: Path, loss: float = 1.0, seed: int = 3) -> dict[str, Any]:
    """The two-vehicle mission with ``loss`` of the packets lost, whole, in process (``fleet_run``: the
    tree's ``FleetRun``): the slowest fleet step (one keyframe of each vehicle), the largest window, the
    surfacings (GPS fixes) per vehicle."""
    import numpy as np

    from fleet.config import load_config

    cfg = load_config(root / "configs" / "two_vehicles.toml", [f"channel.loss_probability={loss}", f"mission.seed={seed}"])
    fleet = fleet_run(cfg)
    step_ms: list[float] = []
    window = 0
    while not fleet.done:
        t0 = time.perf_counter_ns()
        fleet.step()
        step_ms.append((time.perf_counter_ns() - t0) / 1e6)
        window = max(window, *(r.core.estimator.smoother.window_size for r in fleet.runs))
    ms = np.array(step_ms)
    return {"loss": loss, "seed": seed, "keyframes": int(ms.size), "max_window_keyframes": int(window),
            "window_cap": getattr(cfg.estimator, "max_window_keyframes", None),
            "gps_fixes": {r.name: int(r.gps_fixes) for r in fleet.runs},
            "step_median_ms": float(np.median(ms)), "step_p99_ms": float(np.percentile(ms, 99)),
            "step_max_ms": float(ms.max())}


def _probe_loss() -> dict[str, Any]:
    from bench import bench_fleet as bf

    return loss_mission(bf.FleetRun, bf._ROOT)


def _probe_runtime() -> dict[str, Any]:
    from bench import bench_runtime as br

    sweeps = []
    with tempfile.TemporaryDirectory() as d:
        for n in TEAMS:
            if hasattr(br, "start_delay_s"):
                assert br.start_delay_s(n) == RUNTIME_START_DELAY_S[n]
            else:  # the old tree: its run_up reads this at each call
                br.START_DELAY_S = RUNTIME_START_DELAY_S[n]
            if "securities" in inspect.signature(br.sweep).parameters:
                # Plain TCP, as the old tree runs: the engine's change alone (mutual TLS has its own benchmark,
                # bench_runtime --security both).
                sweeps.append(br.sweep(n, RUNTIME_SCALES[n], RUNTIME_DURATION_S, Path(d), dashboard=False,
                                       securities=("none",))[0])
            else:
                sweeps.append(br.sweep(n, RUNTIME_SCALES[n], RUNTIME_DURATION_S, Path(d), dashboard=False))
    return {"duration_s": RUNTIME_DURATION_S, "start_delay_s": RUNTIME_START_DELAY_S, "sweeps": sweeps}


PROBES = {"coverage": _probe_coverage, "smoother": _probe_smoother, "fleet": _probe_fleet,
          "loss": _probe_loss, "runtime": _probe_runtime}


def probe(group: str, tree: Path) -> None:
    """Measure ``group`` against the code of ``tree``; the figures go to stdout as one marked JSON line."""
    sys.path[:] = [str(tree)] + [p for p in sys.path if Path(p or ".").resolve() != _ROOT / "bench"]
    os.chdir(tree)
    import bench

    if Path(bench.__file__).resolve().parent != tree / "bench":
        raise SystemExit(f"bench loaded from {bench.__file__}, not from {tree}")
    figures = PROBES[group]()
    print(_MARK + json.dumps(figures), flush=True)


# ------------------------------------------------------------------------------- driver


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=_ROOT, check=True, capture_output=True, text=True).stdout.strip()


def baseline_tree(rev: str) -> Path:
    """A detached worktree of ``rev`` under ``bench/out/`` (made once, reused while it is at ``rev``)."""
    commit = _git("rev-parse", "--verify", f"{rev}^{{commit}}")
    tree = OUT / f"baseline-{commit[:7]}"
    if tree.exists():
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tree, capture_output=True, text=True).stdout.strip()
        if head != commit:
            raise SystemExit(f"{tree} is at {head[:7] or 'no commit'}, not {commit[:7]}: remove it "
                             f"(git worktree remove --force {tree})")
        return tree
    OUT.mkdir(parents=True, exist_ok=True)
    _git("worktree", "add", "--detach", str(tree), commit)
    return tree


def measure(group: str, tree: Path, python: str) -> dict[str, Any]:
    """Run the ``group`` probe against ``tree`` in a fresh interpreter; its figures and the load around it."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    proc = subprocess.Popen([python, str(Path(__file__).resolve()), "--probe", group, "--tree", str(tree)],
                            cwd=tree, env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    figures = None
    for line in proc.stdout:
        if line.startswith(_MARK):
            figures = json.loads(line[len(_MARK):])
        else:
            print("    " + line, end="", flush=True)
    if proc.wait() != 0 or figures is None:
        print(f"    {group} against {tree} failed (exit {proc.returncode})", flush=True)
    return {"figures": figures, "rc": proc.returncode, "wall_s": time.perf_counter() - t0, "loadavg_1min_before": load0,
            "loadavg_1min_after": os.getloadavg()[0]}


# ------------------------------------------------------------------------------- the table


def _held(sweep: dict[str, Any]) -> str:
    held = sweep["highest_scale_under_1pct_late"]
    lates = ", ".join(f"{r['scale']:g}x {r['late_pct']:.1f} %" if r["late_pct"] is not None else f"{r['scale']:g}x -"
                      for r in sweep["rows"])
    return f"{f'{held:g}x' if held else 'none'} ({lates})"


def table_rows(side: dict[str, Any]) -> dict[str, str]:
    """The goal table's cells for one tree's figures (rows absent from the figures are left out)."""
    cells: dict[str, str] = {}
    if "coverage" in side:
        cov = side["coverage"]["figures"]
        tp = next(r for r in cov["throughput"] if r["levels"] == 64)
        per_seg = tp.get("per_segment_cell_updates_per_s", tp["cell_updates_per_s"])
        cells["coverage"] = f"{tp['cell_updates_per_s'] / 1e6:.2f} M/s (one segment a call: {per_seg / 1e6:.2f} M/s)"
        mem = cov["memory"]
        cells["map"] = f"{mem['build_seconds']:.1f} s, {mem['peak_traced_bytes'] / 2**20:.0f} MiB peak traced"
        rc = cov["recompute"][0]
        cells["recompute"] = f"{1000 * rc['seconds']:.0f} ms (window {rc['window_keyframes']}, {rc['replayed_segments']} replayed)"
    if "smoother" in side:
        rows = {r["window_poses"]: r for r in side["smoother"]["figures"]["rows"]}
        cells["smoother1000"] = f"median {rows[1000]['global_median_ms']:.1f} ms, p99 {rows[1000]['global_p99_ms']:.1f} ms"
        cells["smoother3000"] = f"median {rows[3000]['global_median_ms']:.1f} ms, p99 {rows[3000]['global_p99_ms']:.1f} ms"
    if "fleet" in side:
        rows = side["fleet"]["figures"]["rows"]
        cells["fleet"] = (" / ".join(f"{r['sim_s_per_wall_s']:.0f}" for r in rows) + " (per CPU s: "
                          + " / ".join(f"{r['sim_s'] / r['cpu_s']:.0f}" for r in rows) + ")")
    if "runtime" in side:
        cells["runtime"] = "; ".join(f"N={s['vehicles']}: {_held(s)}" for s in side["runtime"]["figures"]["sweeps"])
    if "loss" in side:
        lo = side["loss"]["figures"]
        cells["loss"] = (f"{lo['step_max_ms']:.0f} ms (window {lo['max_window_keyframes']}, "
                         f"{sum(lo['gps_fixes'].values())} surfacings)")
    return cells


LABELS = {
    "coverage": ("coverage update, 64 levels, one core", ">= 5 M/s"),
    "map": ("2 km x 2 km map at 1 m, fully surveyed: build", "<= 10 s, <= 512 MiB"),
    "recompute": ("last global update of an 8 h mission (solve + recompute)", "<= 50 ms"),
    "smoother1000": ("smoother global update, 1000-pose window", "median <= 5 ms, p99 <= 20 ms"),
    "smoother3000": ("smoother global update, 3000-pose window", "median <= 10 ms"),
    "fleet": ("in-process runner, cooperation, N = 2 / 4 / 8 (sim s per wall s)", ">= 300 / 150 / 60"),
    "runtime": ("fleet up: highest scale with < 1 % late setpoints", "40x N=2, 20x N=4, 10x N=8"),
    "loss": ("slowest fleet step, every packet lost, whole mission in process", "<= 50 ms, window bounded"),
}


def print_table(before: dict[str, Any], after: dict[str, Any], rev: str) -> None:
    b = table_rows({g: m for g, m in before.items() if m["figures"] is not None})
    a = table_rows({g: m for g, m in after.items() if m["figures"] is not None})
    print(f"\nthe speed goals, before ({rev}) and after, one run on this machine")
    for key, (label, goal) in LABELS.items():
        if key in b or key in a:
            print(f"\n{label}\n  before: {b.get(key, '-')}\n  after:  {a.get(key, '-')}\n  goal:   {goal}")


def markdown_table(before: dict[str, Any], after: dict[str, Any], rev: str) -> str:
    """The goal table of a run as Markdown (for docs/benchmarks.md)."""
    b = table_rows({g: m for g, m in before.items() if m["figures"] is not None})
    a = table_rows({g: m for g, m in after.items() if m["figures"] is not None})
    lines = [f"| what | before ({rev}) | after | goal |", "|---|---|---|---|"]
    lines += [f"| {label} | {b.get(key, '-')} | {a.get(key, '-')} | {goal} |"
              for key, (label, goal) in LABELS.items() if key in b or key in a]
    return "\n".join(lines)


def write_json(before: dict[str, Any], after: dict[str, Any], rev: str, commit: str) -> None:
    from bench.common import machine_info

    machine = machine_info()
    (OUT / "before_after.json").write_text(json.dumps(
        {"machine": machine, "baseline": {"rev": rev, "commit": commit}, "after": {"commit": _git("rev-parse", "HEAD")},
         "before": before, "after_figures": after}, indent=2) + "\n")
    if after.get("coverage", {}).get("figures"):
        cov = dict(after["coverage"]["figures"], machine=machine, baseline=before.get("coverage", {}).get("figures"))
        (OUT / "coverage.json").write_text(json.dumps(cov, indent=2) + "\n")
    if after.get("smoother", {}).get("figures"):
        sm = dict(after["smoother"]["figures"], benchmark="smoother", machine_info=machine,
                  baseline=before.get("smoother", {}).get("figures"))
        if after.get("loss", {}).get("figures"):
            sm["total_loss"] = after["loss"]["figures"]
        (OUT / "smoother.json").write_text(json.dumps(sm, indent=2) + "\n")
    print(f"wrote {OUT / 'before_after.json'}, coverage.json, smoother.json")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision of the old code (default %(default)s)")
    p.add_argument("--baseline-python", default=sys.executable, help="interpreter for the old tree")
    p.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS))
    p.add_argument("--show", action="store_true", help="print the table of the last run (bench/out/before_after.json)")
    p.add_argument("--markdown", action="store_true", help="with --show: the table as Markdown")
    p.add_argument("--probe", choices=GROUPS, help=argparse.SUPPRESS)
    p.add_argument("--tree", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.probe:
        probe(args.probe, args.tree.resolve())
        return
    sys.path.insert(0, str(_ROOT))
    if args.show:
        last = json.loads((OUT / "before_after.json").read_text())
        if args.markdown:
            print(markdown_table(last["before"], last["after_figures"], last["baseline"]["rev"]))
        else:
            print_table(last["before"], last["after_figures"], last["baseline"]["rev"])
        return
    old = baseline_tree(args.baseline)
    before: dict[str, Any] = {}
    after: dict[str, Any] = {}
    for group in args.groups:
        print(f"==> {group}: before ({args.baseline})", flush=True)
        before[group] = measure(group, old, args.baseline_python)
        print(f"==> {group}: after", flush=True)
        after[group] = measure(group, _ROOT, sys.executable)
        write_json(before, after, args.baseline, _git("rev-parse", args.baseline))  # what is measured so far
    print_table(before, after, args.baseline)


if __name__ == "__main__":
    main()
