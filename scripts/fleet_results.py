"""The fleet experiments of docs/results.md (cooperative coverage, two vehicles, in process, seeded).

(a) The paper's Table 1 in simulation: adaptive + cooperative, adaptive without communication, zero-error
    and worst-case lawnmowers, each vehicle its own 200 m x 250 m workspace, no scheduled surfacing (the
    adaptive planner surfaces for GPS only when its predicted cross-track sigma would exceed 10 m); and the
    estimator's consistency (NEES) over every seed at 0 % and 50 % loss.
(b) The paper's Fig. 23: position covariance trace against time at 0, 20, 50, 80 and 100 % packet loss,
    filtered and smoothed, on the same lawnmower path so that only the estimator differs.
(c) The paper's Fig. 24: one vehicle gets GPS fixes when it surfaces, the other never does; the other's
    uncertainty drops after its next successful reception.

``python scripts/fleet_results.py [--seeds N] [--out docs]`` writes ``fleet_results.md`` (a section that
``scripts/make_results.py`` includes) and PNGs under ``OUT/results/``; JSON of every run under bench/out.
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

from simulation.executors import open_executor  # noqa: E402
from simulation.experiments import run_cases, summarize_by_label  # noqa: E402

CONFIG = str(REPO / "configs" / "two_vehicles.toml")
TABLE1 = (
    ("adaptive + cooperative", ('mission.planner="adaptive"', "channel.comms=true")),
    ("adaptive, no communication", ('mission.planner="adaptive"', "channel.comms=false")),
    ("zero-error lawnmower", ('mission.planner="zero-error"', "channel.comms=false")),
    ("worst-case lawnmower", ('mission.planner="worst-case"', "channel.comms=false")),
)
LOSSES = (0.0, 0.2, 0.5, 0.8, 1.0)
EXTRA: list[str] = []  # overrides for every mission
EXECUTOR: Executor | None = None  # where the missions run (simulation.executors); None: local worker processes


def _nees_inside(vs: list[dict[str, Any]]) -> float:
    """Fraction of keyframes whose position NEES lies inside the 95 % chi-square band, over vehicles."""
    total = sum(v["nees"]["keyframes"] for v in vs)
    return sum(v["nees"]["inside_95"] * v["nees"]["keyframes"] for v in vs) / total if total else float("nan")


def table1(seeds: list[int]) -> tuple[str, list[dict[str, Any]]]:
    cases = [(label, CONFIG, s, (*ov, *EXTRA)) for label, ov in TABLE1 for s in seeds]
    results = run_cases(cases, executor=EXECUTOR)
    summ = summarize_by_label(results)
    lines = [
        "| planner | path per vehicle (m) | truth covered | truth mean confidence | complete in truth "
        "| complete by own estimate | GPS fixes per vehicle | NEES inside 95 % band |",
        "|---|---|---|---|---|---|---|---|",
    ]
    runs_per_label = {label: [r for r in results if r["label"] == label] for label, _ in TABLE1}
    for label, _ in TABLE1:
        d = summ[label]
        vs = [v for r in runs_per_label[label] for v in r["vehicles"].values()]
        n_veh = len(vs)
        done = round(d["truth_complete"][0] * n_veh)
        own = round(d["estimate_complete"][0] * n_veh)
        lines.append(
            f"| {label} | {d['path_length_m'][0]:.0f} ± {d['path_length_m'][1]:.0f} "
            f"| {100 * d['truth_fraction_covered'][0]:.2f} ± {100 * d['truth_fraction_covered'][1]:.2f} % "
            f"(min {100 * min(v['truth']['fraction_covered'] for v in vs):.2f} %) "
            f"| {d['truth_mean_confidence'][0]:.4f} | {done}/{n_veh} | {own}/{n_veh} "
            f"| {d['gps_fixes'][0]:.1f} | {100 * _nees_inside(vs):.1f} % |"
        )
    coop = summ["adaptive + cooperative"]["path_length_m"][0]
    alone = summ["adaptive, no communication"]["path_length_m"][0]
    lines.append("")
    lines.append(f"Cooperation changes the mean path by {100 * (coop - alone) / alone:+.1f} % (the paper's field trial: −16 %).")
    return "\n".join(lines), results


def consistency(seeds: list[int]) -> tuple[str, list[dict[str, Any]]]:
    """NEES of both vehicles over every seed at 0 % and 50 % loss, on the zero-error lawnmower path."""
    cases = [
        (f"{p:.0%}", CONFIG, s, ('mission.planner="zero-error"', "channel.comms=true", f"channel.loss_probability={p}", *EXTRA))
        for p in (0.0, 0.5) for s in seeds
    ]
    results = run_cases(cases, executor=EXECUTOR)
    lines = [
        "| packet loss | vehicle-missions | keyframes with NEES inside the 95 % band | mean NEES (2 is consistent) "
        "| worst vehicle-mission inside |",
        "|---|---|---|---|---|",
    ]
    for label in ("0%", "50%"):
        vs = [v for r in results if r["label"] == label for v in r["vehicles"].values()]
        lines.append(
            f"| {label} | {len(vs)} | {100 * _nees_inside(vs):.1f} % | {np.mean([v['nees']['mean'] for v in vs]):.2f} "
            f"| {100 * min(v['nees']['inside_95'] for v in vs):.1f} % |"
        )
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
        (f"{p:.0%}", CONFIG, s, ('mission.planner="zero-error"', "channel.comms=true", f"channel.loss_probability={p}", *EXTRA))
        for p in LOSSES for s in seeds
    ]
    results = run_cases(cases, history=True, executor=EXECUTOR)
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
    results = run_cases([("one GPS", CONFIG, seed, (*ov, *EXTRA))], history=True, workers=1)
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


def fleet_section(seeds: int, out: Path) -> str:
    t0 = time.time()
    s = list(range(1, seeds + 1))
    a, ra = table1(s)
    n, rn = consistency(s)
    b, rb = loss_sweep(s[: max(2, min(3, seeds))], out)
    c, rc = one_gps(1, out)
    took = time.time() - t0
    bench = REPO / "bench" / "out"
    bench.mkdir(parents=True, exist_ok=True)
    strip = [{k: v for k, v in r.items()} for r in ra + rn + rb + rc]
    (bench / "fleet_results.json").write_text(json.dumps(strip, indent=1) + "\n")
    return "\n".join([
        "## Two vehicles: cooperative coverage (the paper's Table 1, Figs. 23 and 24)",
        "",
        f"`python scripts/fleet_results.py --seeds {seeds}` (in-process runner, `configs/two_vehicles.toml`: two AUVs side by side,"
        " no scheduled surfacing (GPS only when the predicted cross-track sigma would exceed 10 m), 10 s TDMA slots,"
        " the field trial's loss model at 20 % unless stated; seeds 1 to "
        f"{seeds}; {len(ra) + len(rn) + len(rb) + len(rc)} missions in {took / 60:.0f} min on 2 worker processes).",
        "",
        "### Path length and ground-truth coverage (mean ± std over vehicles and seeds)",
        "",
        a,
        "",
        f"### Consistency of the cooperative estimate (zero-error lawnmower path, seeds 1 to {seeds})",
        "",
        n,
        "",
        "### Position uncertainty against packet loss (zero-error lawnmower path, so that only the estimator differs)",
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
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=str(REPO / "docs"))
    ap.add_argument("--max-duration", type=float, help="cut every mission short (s), for a quick check")
    ap.add_argument("--scheduler", help="run the missions on this Dask scheduler (tcp://HOST:PORT), not locally")
    args = ap.parse_args()
    if args.max_duration is not None:
        EXTRA.append(f"mission.max_duration_s={args.max_duration}")
    out = Path(args.out)
    if args.scheduler:
        global EXECUTOR
        with open_executor(args.scheduler) as EXECUTOR:
            text = fleet_section(args.seeds, out)
    else:
        text = fleet_section(args.seeds, out)
    (out / "fleet_results.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
