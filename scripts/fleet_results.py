"""The fleet experiments of docs/results.md (cooperative coverage, two vehicles, in process, seeded).

(a) The strict criterion (configs/two_vehicles.toml, seeds 1 to ``--seeds``): adaptive + cooperative,
    adaptive without communication, the zero-error lawnmower, the worst-case lawnmower at the sigma the
    mission's rules allow (derived, not chosen), and the tuned lawnmower: an oracle, the smallest constant
    sigma whose lawnmower completes in truth on every seed, found by bisection over those seeds. Paths by
    seed as a picture.
(b) Paper mode against the paper's Table 1 (configs/paper_table1.toml, seeds 1 to ``--paper-seeds``): the
    four cases with the trial's own criterion and conditions, and the same four with the strict criterion.
(c) The estimator's consistency (NEES) over every seed at 0 % and 50 % loss.
(d) The paper's Fig. 23: position covariance trace against time at 0, 20, 50, 80 and 100 % packet loss,
    filtered and smoothed, on the same lawnmower path so that only the estimator differs.
(e) The paper's Fig. 24: one vehicle gets GPS fixes when it surfaces, the other never does; the other's
    uncertainty drops after its next successful reception.

``python scripts/fleet_results.py [--seeds N] [--paper-seeds M] [--out docs]`` writes ``fleet_results.md``
(a section that ``scripts/make_results.py`` includes) and PNGs under ``OUT/results/``; JSON of every run
under bench/out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scripts.nees_reference import consistent_reference  # noqa: E402
from simulation.executors import open_executor  # noqa: E402
from simulation.experiments import (  # noqa: E402
    Case,
    _cache_key,  # where run_cases keeps a mission: --cached-only reads only those
    complete_in_truth,
    run_cases,
    summarize_by_label,
    tune_lawnmower,
)

CONFIG = str(REPO / "configs" / "two_vehicles.toml")
PAPER_CONFIG = str(REPO / "configs" / "paper_table1.toml")
COOP = "adaptive + cooperative"
ALONE = "adaptive, no communication"
ZERO = "zero-error lawnmower"
WORST = "worst-case lawnmower"
TUNED = "tuned lawnmower (oracle)"
# The lawnmowers fly with the team's cooperative estimator, as the adaptive + cooperative case does: only the
# plan differs. Each case's overrides:
STRICT = (
    (COOP, ('mission.planner="adaptive"', "channel.comms=true")),
    (ALONE, ('mission.planner="adaptive"', "channel.comms=false")),
    (ZERO, ('mission.planner="zero-error"', "channel.comms=true")),
    (WORST, ('mission.planner="worst-case"', "channel.comms=true")),
)
PAPER = (
    (COOP, ('mission.planner="adaptive"', "channel.comms=true")),
    (ALONE, ('mission.planner="adaptive"', "channel.comms=false")),
    (ZERO, ('mission.planner="zero-error"', "channel.comms=false")),
    (WORST, ('mission.planner="worst-case"', "channel.comms=true")),
)
# The same workspaces and vehicles under the strict criterion: per-pass credit, the tracking bound, completion
# legs, and, since no plan can bound a dead-reckoned sigma without fixes, GPS on demand at 10 m.
PAPER_STRICT = (
    'coverage.criterion="strict"',
    'coverage.pass_credit="per-pass"',
    "planner.eta_m=1.0",
    "planner.max_completion_legs=20",
    "planner.surface_above_sigma_m=10.0",
    "vehicles.auv1.gps=true",
    "vehicles.auv2.gps=true",
)
# The paper's Table 1 (field trial, one run each): path (m) and coverage (%) of vehicle 1 and vehicle 2.
TABLE1 = {
    COOP: ((1920, 99.2), (1958, 99.0)),
    ALONE: ((2279, 99.2), (2278, 99.2)),
    ZERO: ((1363, 93.9), (1387, 93.2)),
    WORST: ((2565, 99.7), (2563, 99.8)),
}
LOSSES = (0.0, 0.2, 0.5, 0.8, 1.0)
# The consistency and loss experiments: one fixed path that never surfaces (a lawnmower surfaces on demand once
# its predicted sigma passes the bound, which it would at high loss), so that only the estimator differs.
SAME_PATH = ('mission.planner="zero-error"', "channel.comms=true", "planner.surface_above_sigma_m=0.0")
# Every pass credited on both sides of its nadir (planner.credit_ahead): the same cases, passes in pairs.
PAIRS = "planner.credit_ahead=true"
# (the one-side case it pairs with, its label, its overrides)
PAIRED = tuple((label, f"{label}, in pairs", (*ov, PAIRS)) for label, ov in STRICT if label in (COOP, ALONE, WORST))
EXTRA: list[str] = []  # overrides for every mission
CACHE: list[Path] = []  # --resume: where finished missions are kept (see simulation.experiments.run_cases)
CACHED_ONLY: list[bool] = []  # --cached-only: build the section from the kept missions, run none
OMITTED: list[str] = []  # with --cached-only: what was left out, per part
EXECUTOR: Executor | None = None  # where the missions run (simulation.executors); None: local worker processes


def _cache() -> Path | None:
    return CACHE[0] if CACHE else None


def _run(part: str, cases: list[Case], *, history: bool = False, workers: int = 2, note: bool = True) -> list[dict[str, Any]]:
    """``run_cases`` on 2 workers with the cache; with ``--cached-only``, only the cases already kept there
    (``note``: name what was left out)."""
    cache = _cache()
    if CACHED_ONLY and cache is not None:
        keep = [c for c in cases if (cache / f"{_cache_key(c, history)}.json").exists()]
        if note and len(keep) < len(cases):
            OMITTED.append(f"{part}: {len(cases) - len(keep)} of {len(cases)} missions")
        cases = keep
    return run_cases(cases, history=history, workers=workers, cache_dir=cache, executor=EXECUTOR) if cases else []


def _not_run(part: str) -> str:
    return f"Not in this generation ({part}: none of its missions were run; `make results` runs them)."


def _nees_inside(vs: list[dict[str, Any]]) -> float:
    """Fraction of keyframes whose position NEES lies inside the 95 % chi-square band, over vehicles."""
    total = sum(v["nees"]["keyframes"] for v in vs)
    return sum(v["nees"]["inside_95"] * v["nees"]["keyframes"] for v in vs) / total if total else float("nan")


def _vehicles(results: list[dict[str, Any]], label: str) -> list[dict[str, Any]]:
    return [v for r in results if r["label"] == label for v in r["vehicles"].values()]


def _strict_row(label: str, results: list[dict[str, Any]], paper: str) -> str:
    rs = [r for r in results if r["label"] == label]
    vs = _vehicles(results, label)
    d = summarize_by_label(rs)[label]
    p1 = rs[0]["criterion"]["p1"]
    done = sum(v["truth"]["fraction_covered"] > p1 for v in vs)
    own = sum(bool(v["complete"]) for v in vs)
    sig = sorted({float(v["planner_sigma_m"]) for v in vs if v.get("planner_sigma_m") is not None})
    sigma = "per leg" if not sig else ", ".join(f"{x:.2f}" for x in sig)
    return (
        f"| {label} | {sigma} | {d['path_length_m'][0]:.0f} ± {d['path_length_m'][1]:.0f} "
        f"| {100 * d['truth_fraction_covered'][0]:.2f} % (min {100 * min(v['truth']['fraction_covered'] for v in vs):.2f} %) "
        f"| {done}/{len(vs)} | {own}/{len(vs)} | {d['gps_fixes'][0]:.1f} | {100 * _nees_inside(vs):.1f} % | {paper} |"
    )


def _tuned_case(seed: int, sigma: float) -> Case:
    """A mission of the oracle search at ``sigma``, exactly as ``tune_lawnmower`` runs it."""
    ov = ("channel.comms=true", *EXTRA, 'mission.planner="worst-case"', f"planner.worst_case_sigma_m={sigma}")
    return (TUNED, CONFIG, seed, ov)


def _oracle_bracket(
    seeds: list[int], derived: float, worst: list[dict[str, Any]]
) -> tuple[float, float, list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """With --cached-only: the oracle's bisection steps as far as the kept missions settle them.

    Returns the bracket (lo, hi] that holds the oracle's sigma, the missions at lo (one failed) and at hi (all
    passed; at first the worst-case lawnmower's, which plans with the derived sigma), and each step.
    """
    lo, hi, lo_runs, hi_runs, steps = 0.0, derived, [], worst, []
    while hi - lo > 0.5:
        mid = round(0.5 * (lo + hi) / 0.5) * 0.5
        if mid <= lo or mid >= hi:
            break
        rs = _run("oracle search", [_tuned_case(sd, mid) for sd in seeds], note=False)  # a failing step stops early
        bad = [int(r["seed"]) for r in rs if not complete_in_truth(r)]
        if bad:
            lo, lo_runs = mid, rs
            steps.append(f"{mid:.2f} m fails (seed {', '.join(map(str, bad))}; {len(rs)} seeds run)")
        elif len(rs) == len(seeds):
            hi, hi_runs = mid, rs
            steps.append(f"{mid:.2f} m passes ({len(rs)} seeds run)")
        else:
            steps.append(f"{mid:.2f} m not settled ({len(rs)} of {len(seeds)} seeds run, none failed)" if rs else f"{mid:.2f} m not run")
            break
    return lo, hi, lo_runs, hi_runs, steps


def _mean_path(runs: list[dict[str, Any]]) -> float:
    return float(np.mean([v["path_length_m"] for r in runs for v in r["vehicles"].values()])) if runs else float("nan")


def _tuned_bound_row(lo: float, hi: float, lo_runs: list[dict[str, Any]], hi_runs: list[dict[str, Any]]) -> str:
    """The oracle's row when only its bracket is known: its path lies between the lawnmowers' at lo and hi."""
    cells = [f"≥ {_mean_path(lo_runs):.0f} (at {lo:.2f} m)"] if lo_runs else []
    cells += [f"≤ {_mean_path(hi_runs):.0f} (at {hi:.2f} m)"] if hi_runs else []
    return f"| {TUNED} | in ({lo:.2f}, {hi:.2f}] | {', '.join(cells) or '–'} | – | – | – | – | – | – |"


def strict_table(seeds: list[int], out: Path) -> tuple[str, list[dict[str, Any]], float]:
    """Table (a) and the picture of paths by seed; returns the text, every run and the oracle search's wall time."""
    results = _run("strict table", [(label, CONFIG, s, (*ov, *EXTRA)) for label, ov in STRICT for s in seeds])
    # A row is over every seed or not shown (with --cached-only a planner may have only some of its missions).
    labels = [label for label, _ in STRICT if sum(r["label"] == label for r in results) == len(seeds)]
    results = [r for r in results if r["label"] in labels]
    if not labels:
        return _not_run("strict table"), [], 0.0
    derived = max((v["planner_sigma_m"] for v in _vehicles(results, WORST)), default=float("nan"))
    t0 = time.time()
    paper_cells = {COOP: "1920 / 1958", ALONE: "2279 / 2278", ZERO: "1363 / 1387", WORST: "2565 / 2563", TUNED: "–"}
    lines = [
        "| planner | planning sigma (m) | path per vehicle (m) | truth covered (mean, min) | complete in truth "
        "| complete by own estimate | GPS fixes per vehicle | NEES inside 95 % band | paper, Table 1 (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_strict_row(label, results, paper_cells[label]) for label in labels]
    path = {label: float(np.mean([v["path_length_m"] for v in _vehicles(results, label)])) for label in labels}
    plot_tuned = False  # the oracle's missions are drawn once its sigma is found (not a bracket's probes)
    if CACHED_ONLY and np.isfinite(derived):
        lo, hi, lo_runs, hi_runs, steps = _oracle_bracket(seeds, derived, [r for r in results if r["label"] == WORST])
        tried = "; ".join(steps) or "no step run"
        if hi - lo <= 0.5 and hi_runs and hi_runs[0]["label"] == TUNED:  # settled: the oracle's own missions
            results += hi_runs
            lines.append(_strict_row(TUNED, results, paper_cells[TUNED]))
            path[TUNED] = _mean_path(hi_runs)
            against, plot_tuned = f"{path[COOP] / path[TUNED]:.2f}", True
        else:
            lines.append(_tuned_bound_row(lo, hi, lo_runs, hi_runs))
            results += lo_runs + [r for r in hi_runs if r["label"] == TUNED]
            bounds = [f"at least {path[COOP] / _mean_path(hi_runs):.2f} (its path is at most the lawnmower's at {hi:.2f} m)"] if hi_runs else []
            bounds += [f"at most {path[COOP] / _mean_path(lo_runs):.2f} (its path is at least the lawnmower's at {lo:.2f} m)"] if lo_runs else []
            against = "; ".join(bounds) + ", the bisection not finished"
        search = f"bisection to 0.5 m, as far as it was run here: {tried}; its sigma lies in ({lo:.2f}, {hi:.2f}] m"
    elif np.isfinite(derived):
        tuned = tune_lawnmower(
            CONFIG, seeds, hi_m=derived, overrides=("channel.comms=true", *EXTRA), tol_m=0.5, label=TUNED, cache_dir=_cache(),
            executor=EXECUTOR,
        )
        results += tuned.runs
        plot_tuned = True
        lines.append(_strict_row(TUNED, results, paper_cells[TUNED]))
        path[TUNED] = float(np.mean([v["path_length_m"] for v in _vehicles(results, TUNED)]))
        tried = "; ".join(f"{s:.2f} m {'passes' if ok else 'fails'} ({len(run)} seeds run)" for s, ok, run in tuned.evaluations)
        if not np.isfinite(tuned.sigma_m):
            tried += f"; no sigma up to {derived:.1f} m completes on every seed: the tuned row shows the missions at {derived:.1f} m"
        against = f"{path[COOP] / path[TUNED]:.2f}"
        search = f"bisection to 0.5 m; tried: {tried}"
    tune_s = time.time() - t0
    lines += ["", _strict_summary(path, derived, against if np.isfinite(derived) else "", search if np.isfinite(derived) else "",
                                  len(seeds), tune_s)]
    lines += ["", "![path per vehicle against seed, each planner](results/fleet_path_by_seed.png)"]
    _path_plot([r for r in results if r["label"] != TUNED or plot_tuned], seeds, out)
    return "\n".join(lines), results, tune_s


def pairs_table(seeds: list[int], strict_path: dict[str, float]) -> tuple[str, list[dict[str, Any]]]:
    """Table (a'): the strict table's adaptive and worst-case cases with every pass credited on both sides."""
    results = _run("passes in pairs", [(label, CONFIG, s, (*ov, *EXTRA)) for _, label, ov in PAIRED for s in seeds])
    if any(sum(r["label"] == label for r in results) < len(seeds) for _, label, _ in PAIRED):
        return _not_run("passes in pairs"), results
    lines = [
        "| planner | planning sigma (m) | path per vehicle (m) | truth covered (mean, min) | complete in truth "
        "| complete by own estimate | GPS fixes per vehicle | NEES inside 95 % band | one side only (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    path = {base: _mean_path([r for r in results if r["label"] == label]) for base, label, _ in PAIRED}
    for base, label, _ in PAIRED:
        lines.append(_strict_row(label, results, f"{strict_path[base]:.0f}" if base in strict_path else "–"))
    coop, alone, worst = path[COOP], path[ALONE], path[WORST]
    saved = [f"{base}: {100 * (path[base] - strict_path[base]) / strict_path[base]:+.0f} %"
             for base, _, _ in PAIRED if base in strict_path]
    lines += [
        "",
        f"In pairs, against one side only: {'; '.join(saved)}. In pairs, adaptive + cooperative is "
        f"{coop / worst:.2f} of the worst-case lawnmower's path, and cooperation {100 * (coop - alone) / alone:+.1f} % "
        "of the path. With both sides credited the spacing depends less on sigma (the lawnmower's tracks alternate "
        "20 / 44 m apart at sigma 0 and 12.5 / 36 m at 10 m, against 20 and 12.5 m with one side), so adapting to the "
        "sigma a vehicle has, and lowering it by cooperation, buys little path; and the guarantee then rests on a single "
        "pass's far side for most cells, at the sigma that pass has. That is why it is off by default.",
    ]
    return "\n".join(lines), results


def _strict_summary(path: dict[str, float], derived: float, against: str, search: str, n_seeds: int, tune_s: float) -> str:
    """The paragraph under the strict table: the ratios the issue asks for, and what each baseline is."""
    out = []
    if COOP in path and WORST in path:
        out.append(f"Adaptive + cooperative against the worst-case lawnmower: {path[COOP] / path[WORST]:.2f} of its path.")
    if against:
        out.append(f"Against the tuned lawnmower: {against}.")
    if COOP in path and ALONE in path:
        out.append(f"Cooperation against no communication: {100 * (path[COOP] - path[ALONE]) / path[ALONE]:+.1f} % of the "
                   "path (the paper's trial: −16 %).")
    if np.isfinite(derived):
        out.append(
            f"The worst-case lawnmower's sigma is derived from the mission ({derived:.1f} m: the surfacing bound, "
            "`planner.surface_above_sigma_m`; the lawnmower surfaces on demand like the adaptive planner, so no leg "
            "is flown with more). The tuned lawnmower is an oracle: the smallest constant sigma whose lawnmower "
            f"completes in truth on every one of these {n_seeds} seeds, found with the truth of every seed "
            f"({search}; {tune_s / 60:.0f} min). It is the best this fixed plan can do with hindsight, which no vehicle has."
        )
    return " ".join(out)


def _path_plot(results: list[dict[str, Any]], seeds: list[int], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for label, marker in ((COOP, "o"), (ALONE, "s"), (ZERO, "v"), (WORST, "^"), (TUNED, "D")):
        rs = sorted((r for r in results if r["label"] == label), key=lambda r: int(r["seed"]))
        x = [int(r["seed"]) for r in rs]
        y = [float(np.mean([v["path_length_m"] for v in r["vehicles"].values()])) for r in rs]
        line = ax.plot(x, y, marker=marker, label=label)[0]
        miss = [(xi, yi) for xi, yi, r in zip(x, y, rs, strict=True) if not complete_in_truth(r)]
        if miss:
            ax.plot(*zip(*miss, strict=True), "x", color=line.get_color(), ms=10, mew=2)
    ax.set_xlabel("seed")
    ax.set_ylabel("path per vehicle, mean of the two (m)")
    ax.set_xticks(seeds)
    ax.set_title("Strict criterion, two vehicles: path by seed (x: a vehicle below the criterion in truth)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    (out / "results").mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "results" / "fleet_path_by_seed.png", dpi=110)
    plt.close(fig)


def _per_vehicle(results: list[dict[str, Any]], label: str, name: str, key: str) -> tuple[float, float]:
    xs = []
    for r in results:
        if r["label"] != label:
            continue
        v = r["vehicles"][name]
        xs.append(v["path_length_m"] if key == "path" else 100.0 * v["truth_trial" if key == "trial" else "truth"]["mean_confidence"])
    return float(np.mean(xs)), float(np.std(xs, ddof=1)) if len(xs) > 1 else 0.0


def paper_table(seeds: list[int]) -> tuple[str, list[dict[str, Any]]]:
    """Table (b): paper mode against Table 1, and the strict criterion in the same workspaces."""
    cases = [(label, PAPER_CONFIG, s, (*ov, *EXTRA)) for label, ov in PAPER for s in seeds]
    cases += [(f"strict: {label}", PAPER_CONFIG, s, (*ov, *PAPER_STRICT, *EXTRA)) for label, ov in PAPER for s in seeds]
    results = _run("paper table", cases)
    if not any(r["label"] == label for r in results for label, _ in PAPER):
        return _not_run("paper table"), results
    lines = [
        "| case | V1 path (m) | V2 path (m) | Table 1 path V1 / V2 (m) | V1 mean confidence (%) | V2 mean confidence (%) "
        "| Table 1 coverage V1 / V2 (%) | cells at w_th in truth, V1 / V2 (%) | strict criterion: V1 / V2 path (m) "
        "| strict: complete in truth |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    order, near = [], []
    for label, _ in PAPER:
        (p1, c1), (p2, c2) = TABLE1[label]
        a = [_per_vehicle(results, label, n, "path") for n in ("auv1", "auv2")]
        c = [_per_vehicle(results, label, n, "trial") for n in ("auv1", "auv2")]
        sl = f"strict: {label}"
        sa = [_per_vehicle(results, sl, n, "path") for n in ("auv1", "auv2")]
        svs = _vehicles(results, sl)
        done = sum(v["truth"]["fraction_covered"] > 0.99 for v in svs)
        strict_cells = f"{sa[0][0]:.0f} / {sa[1][0]:.0f} | {done}/{len(svs)}" if svs else "– | –"
        order.append((0.5 * (a[0][0] + a[1][0]), label))
        near += [(abs(a[i][0] - (p1, p2)[i]) <= 0.15 * (p1, p2)[i], abs(c[i][0] - (c1, c2)[i]) <= 1.0) for i in (0, 1)]
        frac = [100.0 * np.mean([r["vehicles"][n]["truth"]["fraction_covered"] for r in results if r["label"] == label]) for n in ("auv1", "auv2")]
        lines.append(
            f"| {label} | {a[0][0]:.0f} ± {a[0][1]:.0f} | {a[1][0]:.0f} ± {a[1][1]:.0f} | {p1} / {p2} "
            f"| {c[0][0]:.2f} ± {c[0][1]:.2f} | {c[1][0]:.2f} ± {c[1][1]:.2f} | {c1} / {c2} "
            f"| {frac[0]:.1f} / {frac[1]:.1f} | {strict_cells} |"
        )
    ranked = " < ".join(label for _, label in sorted(order))
    coop = np.mean([v["path_length_m"] for v in _vehicles(results, COOP)])
    alone = np.mean([v["path_length_m"] for v in _vehicles(results, ALONE)])
    strict = [v["path_length_m"] for label, _ in PAPER for v in _vehicles(results, f"strict: {label}")]
    p_all = np.mean([v["path_length_m"] for label, _ in PAPER for v in _vehicles(results, label)])
    cost = f" Over the four cases the strict criterion costs {100 * (np.mean(strict) - p_all) / p_all:+.0f} % of path." if strict else ""
    lines += [
        "",
        f"By path: {ranked} (Table 1: zero-error < adaptive + cooperative < adaptive, no communication < worst-case). "
        f"Cooperation: {100 * (coop - alone) / alone:+.1f} % of the path (Table 1: −16 %). Of the eight mean paths, "
        f"{sum(x for x, _ in near)} are within 15 % of Table 1's; of the eight mean confidences, {sum(y for _, y in near)} "
        f"are within one point of Table 1's.{cost}",
    ]
    return "\n".join(lines), results


def consistency(seeds: list[int], strict_runs: list[dict[str, Any]]) -> tuple[str, list[dict[str, Any]]]:
    """NEES of both vehicles over every seed at 0 % and 50 % loss on the zero-error lawnmower path, and of the
    strict table's adaptive + cooperative runs, against an exactly consistent estimator's."""
    cases = [
        (f"{p:.0%}", CONFIG, s, (*SAME_PATH, f"channel.loss_probability={p}", *EXTRA))
        for p in (0.0, 0.5) for s in seeds
    ]
    results = _run("consistency", cases)
    groups = {f"lawnmower path, {label} loss": [v for r in results if r["label"] == label for v in r["vehicles"].values()]
              for label in ("0%", "50%")}
    groups[f"{COOP} (strict table)"] = _vehicles(strict_runs, COOP)
    groups = {k: vs for k, vs in groups.items() if vs}
    if not groups:
        return _not_run("consistency"), results
    lines = [
        "| estimate | vehicle-missions | keyframes with NEES inside the 95 % band | mean NEES (2 is consistent) "
        "| worst vehicle-mission inside | a consistent estimator: expected worst of as many, mean NEES bound (95 %) |",
        "|---|---|---|---|---|---|",
    ]
    rng = np.random.default_rng(2)
    keyframes = [v["nees"]["keyframes"] for vs in groups.values() for v in vs]
    ref = consistent_reference(duration_s=int(np.mean(keyframes)))
    high = []
    for name, vs in groups.items():
        m = float(np.mean([v["nees"]["mean"] for v in vs]))
        q95 = ref.mean_nees_quantile(len(vs), 0.95, rng)
        if m > q95:
            high.append(name)
        lines.append(
            f"| {name} | {len(vs)} | {100 * _nees_inside(vs):.1f} % | {m:.2f} | {100 * min(v['nees']['inside_95'] for v in vs):.1f} % "
            f"| {100 * ref.expected_worst(len(vs), rng):.1f} %, {q95:.2f} |"
        )
    lines.append(
        f"| reference: an exactly consistent estimator | {len(ref.inside)} | {100 * ref.inside.mean():.1f} % "
        f"| {ref.mean_nees.mean():.2f} | {100 * ref.inside.min():.1f} % | |"
    )
    verdict = (f"the mean NEES is above a consistent estimator's bound for {', '.join(high)}: overconfident there."
               if high else "every group's mean NEES is within a consistent estimator's bound.")
    lines += [
        "",
        "The reference is a linear dead-reckoning model of one vehicle on the same boustrophedon with the mission's "
        "own noise (DVL, heading random walk, the estimator's prior), whose errors are drawn from the model its "
        "covariance is propagated with (`scripts/nees_reference.py`): consistent by construction. Even so, one mission's "
        f"fraction inside the band is below 80 % in {100 * float(np.mean(ref.inside < 0.8)):.1f} % of its missions. A "
        "mission's keyframes are not independent: the error is a random walk and stays large for long stretches once "
        "it is large. So the worst vehicle-mission is not a test of consistency; the fraction inside over many missions "
        "and the mean NEES over missions are: " + verdict,
    ]
    return "\n".join(lines), results


def _mean_curves(results: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    curves = [v["history"][key] for r in results for v in r["vehicles"].values()]
    times = [v["history"]["t_s"] for r in results for v in r["vehicles"].values()]
    n = min(len(c) for c in curves)
    return np.array(times[0][:n]), np.mean([c[:n] for c in curves], axis=0)


def loss_sweep(seeds: list[int], out: Path) -> tuple[str, list[dict[str, Any]]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [
        (f"{p:.0%}", CONFIG, s, (*SAME_PATH, f"channel.loss_probability={p}", *EXTRA))
        for p in LOSSES for s in seeds
    ]
    results = _run("packet loss", cases, history=True)
    if len({r["label"] for r in results}) < len(LOSSES):
        return _not_run("packet loss"), results
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    lines = ["| packet loss | packets used per vehicle | final smoothed trace (m²) | NEES inside 95 % band |", "|---|---|---|---|"]
    finals = {}
    for p in LOSSES:
        label = f"{p:.0%}"
        rs = [r for r in results if r["label"] == label]
        for i, key in enumerate(("filtered_trace_m2", "smoothed_trace_m2")):
            t, c = _mean_curves(rs, key)
            ax[i].plot(t / 60.0, c, label=f"{label} loss")
        vs = [v for r in rs for v in r["vehicles"].values()]
        final = float(np.mean([v["history"]["smoothed_trace_m2"][-1] for v in vs]))
        finals[p] = final
        used = float(np.mean([len(v.get("packets_used_at_s", [])) for v in vs]))
        inside = float(np.mean([v["nees"]["inside_95"] for v in vs]))
        lines.append(f"| {label} | {used:.0f} | {final:.1f} | {100 * inside:.1f} % |")
    for i, title in enumerate(("filtered (newest pose)", "smoothed (latest window estimate)")):
        ax[i].set_title(f"position covariance trace, {title}")
        ax[i].set_xlabel("mission time (min)")
        ax[i].grid(alpha=0.3)
    ax[0].set_ylabel("trace (m²)")
    ax[1].legend()
    fig.tight_layout()
    (out / "results").mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "results" / "fleet_loss_cov_trace.png", dpi=110)
    plt.close(fig)
    lines.append("")
    lines.append(
        f"At 50 % loss the final smoothed trace is {100 * (finals[0.5] - finals[0.0]) / finals[0.0]:+.1f} % of the "
        f"lossless one; at 100 % (no communication) {100 * (finals[1.0] - finals[0.0]) / finals[0.0]:+.0f} %."
    )
    lines.append("")
    lines.append("![covariance trace against time at five packet-loss rates](results/fleet_loss_cov_trace.png)")
    return "\n".join(lines), results


def one_gps(seed: int, out: Path) -> tuple[str, list[dict[str, Any]]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ov = ('mission.planner="zero-error"', "channel.comms=true", "planner.surface_every_tracks=1",
          "vehicles.auv2.gps=false")
    results = _run("one GPS", [("one GPS", CONFIG, seed, (*ov, *EXTRA))], history=True, workers=1)
    if not results:
        return _not_run("one GPS"), results
    r = results[0]
    v1, v2 = r["vehicles"]["auv1"], r["vehicles"]["auv2"]
    t = np.array(v2["history"]["t_s"])
    c = np.array(v2["history"]["filtered_trace_m2"])
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(t / 60.0, c, color="tab:red", label="auv2 (no GPS), filtered trace")
    ax.plot(np.array(v1["history"]["t_s"]) / 60.0, v1["history"]["filtered_trace_m2"], color="tab:blue", alpha=0.6,
            label="auv1 (GPS at the surface)")
    fixes = v1["gps_fix_times_s"]
    for f in fixes:
        ax.axvline(f / 60.0, color="tab:blue", alpha=0.08)
    rx = np.array(v2.get("packets_used_at_s", []))
    if rx.size:
        ax.plot(rx / 60.0, np.interp(rx, t, c), "v", color="k", ms=3, label="auv2 uses a packet from auv1")
    ax.set_xlabel("mission time (min)")
    ax.set_ylabel("position covariance trace (m²)")
    ax.set_title("One vehicle with GPS, one without (blue bands: auv1's fixes)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "results" / "fleet_one_gps.png", dpi=110)
    plt.close(fig)
    # Drops: auv2's trace just before and just after each of auv1's packets it used that followed a fix.
    drops = []
    for f_end in _fix_bursts(fixes):
        nxt = rx[rx > f_end]
        if nxt.size:
            k = int(np.searchsorted(t, nxt[0]))
            if 1 <= k < len(c) - 1:
                drops.append((c[k - 1], c[min(k + 1, len(c) - 1)]))
    lines = [
        f"auv1 surfaced {len(_fix_bursts(fixes))} times ({len(fixes)} fixes); auv2 never had a fix. After each surfacing,"
        f" auv2's first packet from auv1 took its covariance trace from {np.mean([a for a, _ in drops]):.1f} m² to "
        f"{np.mean([b for _, b in drops]):.1f} m² on average ({len(drops)} drops)." if drops else "no drops measured",
        f"auv2 ends with a trace of {v2['final_cov_trace_m2']:.1f} m²; auv1 with {v1['final_cov_trace_m2']:.1f} m².",
        "",
        "![auv2's covariance with and without auv1's packets](results/fleet_one_gps.png)",
    ]
    return "\n".join(lines), results


def _fix_bursts(times: list[float], gap_s: float = 60.0) -> list[float]:
    """The last fix time of each surfacing."""
    out: list[float] = []
    for t in sorted(times):
        if out and t - out[-1] < gap_s:
            out[-1] = t
        else:
            out.append(t)
    return out


def criteria(paper_results: list[dict[str, Any]]) -> str:
    """The paragraph on what each criterion guarantees, with the paper-mode runs' own truth figures."""
    adaptive = [v for label in (COOP, ALONE) for v in _vehicles(paper_results, label)]
    frac = [100.0 * v["truth"]["fraction_covered"] for v in adaptive]
    mean = [100.0 * v["truth_trial"]["mean_confidence"] for v in adaptive]
    return (
        "What each criterion guarantees. **Strict** (the default, `coverage.criterion = \"strict\"`): every cell the "
        "survey counts as covered has a probability of at least P2 = 0.5 that the sonar saw it with a confidence of "
        "w_th = 0.95 or more, given the estimated poses and their covariance, and more than P1 = 99 % of the cells are "
        "such cells. The planners credit a pass only with the Theorem 1 lower bound of that probability and never with "
        "its own nadir, so the guarantee holds in the planning model, and in truth as far as the covariance is honest "
        "(the NEES figures below). **Paper** (`coverage.criterion = \"paper\"`, what the trial's code did): the grid "
        "mean of each cell's mean confidence reaches the completion value 0.99. Tracks are placed at the effective "
        "range, which leaves the nadir out, and the survey stops once the next track would lie beyond the far edge. "
        "It guarantees an average, not cells"
        + (f": in the paper-mode runs above, the adaptive surveys reach a mean confidence of {np.mean(mean):.1f} % (the "
           f"trial's ground truth) while only {np.mean(frac):.1f} % of their cells (min {min(frac):.1f} %) reach w_th in "
           "truth; the strict criterion asks for more than 99 % of them." if adaptive else ".")
    )


def fleet_section(seeds: int, paper_seeds: int, out: Path) -> str:
    t0 = time.time()
    s = list(range(1, seeds + 1))
    a, ra, tune_s = strict_table(s, out)
    t_a = time.time() - t0
    strict_path = {label: _mean_path([r for r in ra if r["label"] == label]) for label in (COOP, ALONE, WORST)}
    pa, rpa = pairs_table(s, {k: v for k, v in strict_path.items() if np.isfinite(v)})
    t1 = time.time()
    p, rp = paper_table(list(range(1, paper_seeds + 1)))
    t_p = time.time() - t1
    s10 = s[: min(10, seeds)]
    n, rn = consistency(s10, ra)
    b, rb = loss_sweep(s10[: max(2, min(3, len(s10)))], out)
    c, rc = one_gps(1, out)
    took = time.time() - t0
    bench = REPO / "bench" / "out"
    bench.mkdir(parents=True, exist_ok=True)
    strip = [{k: v for k, v in r.items()} for r in ra + rpa + rp + rn + rb + rc]
    (bench / "fleet_results.json").write_text(json.dumps(strip, indent=1) + "\n")
    return "\n".join([
        "## Two vehicles: cooperative coverage (the paper's Table 1, Figs. 23 and 24)",
        "",
        f"`python scripts/fleet_results.py --seeds {seeds} --paper-seeds {paper_seeds}` (in-process runner; "
        f"{len(ra) + len(rpa) + len(rp) + len(rn) + len(rb) + len(rc)} missions in {took / 60:.0f} min on 2 worker processes)."
        + (f" Built with `--cached-only` from the missions kept by an earlier run in `--resume`'s directory (their own "
           f"wall time is not in this figure); left out: {'; '.join(OMITTED) or 'nothing'}." if CACHED_ONLY else ""),
        "",
        f"### Strict criterion: path length and ground-truth coverage (mean ± std over vehicles and seeds 1 to {seeds})",
        "",
        "`configs/two_vehicles.toml`: two AUVs side by side, each its own 200 m × 250 m, no scheduled surfacing (GPS "
        "only when the predicted cross-track sigma of the next leg would exceed 10 m), 10 s TDMA slots, the field "
        "trial's loss model at 20 %. Truth is the true track through the sensor curve; a vehicle completes in truth when "
        f"more than 99 % of its cells reach w_th = 0.95. The lawnmowers fly with the team's cooperative estimator. "
        f"{len(ra)} missions in {t_a / 60:.0f} min, of which the oracle search {tune_s / 60:.0f} min.",
        "",
        a,
        "",
        f"### Strict criterion with every pass credited on both sides (`planner.credit_ahead = true`; seeds 1 to {seeds})",
        "",
        "The same missions, with the adaptive planner and the lawnmowers crediting each flown pass on both sides of its "
        "nadir instead of only behind it: a pass whose nadir the previous pass's far side covers leaves nothing behind, "
        "so the passes come in pairs. The lawnmowers use the same rule at their one sigma, so that the comparison is "
        "between adapting and not, not between two spacing rules. The last column is the row's path with one side only "
        "(the table above).",
        "",
        pa,
        "",
        f"### Paper mode against the paper's Table 1 (seeds 1 to {paper_seeds})",
        "",
        "`configs/paper_table1.toml`: the trial's two workspaces side by side (V1 the left, V2 the middle one), its "
        "sonar curve, 1 m/s, 10 s TDMA with 20 % loss, and no GPS during the mission: the vehicles dead-reckon "
        "(0.047 m²/s of position variance per axis, as in the trial's logs) and use acoustic ranges only. Paper mode "
        "(`coverage.criterion = \"paper\"`): tracks at the effective range (expected confidence above 0.95, as the "
        "trial's code computed it) beyond the edge of the cells whose mean confidence reaches 0.99; the lawnmowers are "
        "the same rule at a fixed sigma (0, and the dead-reckoned sigma of their own survey); the zero-error lawnmower "
        "dead-reckons alone. Mean confidence is the trial's own ground truth: the true track through the coverage "
        "map with a sigma of 1 m, stepping every 0.5 m, as its playback maps were made. The strict columns fly the "
        "same vehicles with the strict criterion, which needs fixes: GPS on demand at 10 m. "
        f"{len(rp)} missions in {t_p / 60:.0f} min.",
        "",
        p,
        "",
        criteria(rp),
        "",
        f"### Consistency of the cooperative estimate (zero-error lawnmower path at two loss rates, seeds 1 to {len(s10)}; "
        f"the strict table's adaptive + cooperative runs, seeds 1 to {seeds})",
        "",
        n,
        "",
        "### Position uncertainty against packet loss (the zero-error lawnmower path, never surfacing, so that only the estimator differs)",
        "",
        b,
        "",
        "### One vehicle with GPS, one without",
        "",
        c,
        "",
    ])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds of the strict table (1 to N)")
    ap.add_argument("--paper-seeds", type=int, default=10, help="seeds of the paper-mode table (1 to N)")
    ap.add_argument("--out", default=str(REPO / "docs"))
    ap.add_argument("--max-duration", type=float, help="cut every mission short (s), for a quick check")
    ap.add_argument("--resume", metavar="DIR", help="keep finished missions in DIR and reuse them (an interrupted run resumes)")
    ap.add_argument("--cached-only", action="store_true", help="with --resume: build from the missions in DIR, run none")
    ap.add_argument("--scheduler", help="run the missions on this Dask scheduler (tcp://HOST:PORT), not locally")
    args = ap.parse_args()
    if args.resume:
        CACHE.append(Path(args.resume))
        if args.cached_only:
            CACHED_ONLY.append(True)
    if args.max_duration is not None:
        EXTRA.append(f"mission.max_duration_s={args.max_duration}")
    out = Path(args.out)
    if args.scheduler:
        global EXECUTOR
        with open_executor(args.scheduler) as EXECUTOR:
            text = fleet_section(args.seeds, args.paper_seeds, out)
    else:
        text = fleet_section(args.seeds, args.paper_seeds, out)
    (out / "fleet_results.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
