"""The results of a distributed run (``fleet up``), gathered from the files its processes wrote.

Each agent writes ``agent_<name>.json`` (its core's summary, counters, tracks and plan) and
``agent_<name>_coverage.npz`` (its map); the simulator ``sim.json`` and ``sim_<name>.npz`` (truth); a
``fleet mavsim`` its truth log ``mavsim_<name>.csv``; the emulator ``traffic.json``. From them this builds
the same :class:`~fleet.results.MissionResult` as ``fleet run`` and the same pictures.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from commands.pictures import write_vehicle_pictures
from fleet.config import Config
from fleet.results import CoverageFigures, MissionResult, VehicleMaps, VehicleResult

__all__ = ["accounting", "accounting_line", "merge_results", "print_summary", "traffic_line"]

_NO_TRACK = np.zeros((0, 2))


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


@dataclass(frozen=True, slots=True, eq=False)
class _Truth:
    """A vehicle's ground truth, from the simulator or a mavsim's truth log."""

    path_length_m: float
    figures: CoverageFigures
    track: npt.NDArray[np.float64]  # (n, 2) east, north
    confidence: npt.NDArray[np.floating]
    final_en_m: tuple[float, float]
    mavsim: dict[str, Any] | None = None


def _sim_truth(out: Path, name: str, sim: Mapping[str, Any]) -> _Truth | None:
    s = sim.get("vehicles", {}).get(name)
    npz = out / f"sim_{name}.npz"
    if s is None or not npz.exists():
        return None
    with np.load(npz) as z:
        track, grid = z["track"], z["truth_confidence"]
    ft = s["final_truth"]
    return _Truth(float(s["path_length_m"]), CoverageFigures.from_dict(s["truth"]), track[:, 1:], grid,
                  (float(ft["east_m"]), float(ft["north_m"])))


def _mavsim_truth(cfg: Config, name: str, out: Path, agent: Mapping[str, Any]) -> _Truth | None:
    """The truth of a MAVLink vehicle simulated by ``fleet mavsim``, from its truth log and the recording
    intervals its agent's driver noted; None without the log."""
    from simulation.mavsim_truth import mavsim_truth

    truth_log = out / f"mavsim_{name}.csv"
    if not truth_log.exists():
        return None
    stats = agent.get("driver_stats") or {}
    recording = stats.get("recording_s") if isinstance(stats, dict) else None
    try:
        m = mavsim_truth(cfg, name, truth_log, recording if isinstance(recording, list) else [],
                         float(agent["final_belief"]["t_s"]))
    except OSError as exc:
        print(f"warning: {truth_log} cannot be read: {exc}", file=sys.stderr)
        return None
    if m is None:
        return None
    figures = CoverageFigures(fraction_covered=m.fraction_covered, mean_confidence=m.mean_confidence)
    return _Truth(m.path_length_m, figures, m.track[:, 1:], m.confidence, (m.final_east_m, m.final_north_m),
                  mavsim={"truth_log": truth_log.name, "rows": m.rows, "bad_rows": m.bad_rows})


def _vehicle(cfg: Config, name: str, agent: Mapping[str, Any], truth: _Truth | None, sim: Mapping[str, Any]) -> VehicleResult:
    fb = agent["final_belief"]
    runtime: dict[str, Any] = {
        "driver": agent["driver"],
        "finished": agent["finished"],
        **agent["runtime"],
        "driver_stats": agent["driver_stats"],
        "sim": sim.get("vehicles", {}).get(name, {}).get("stats"),
    }
    if truth is not None and truth.mavsim is not None:
        runtime["mavsim"] = truth.mavsim
    return VehicleResult.from_core(
        agent["summary"],
        # A real vehicle has no truth: its path is the estimated one.
        path_length_m=truth.path_length_m if truth is not None else float(agent["est_path_m"]),
        truth=truth.figures if truth is not None else None,
        final_position_error_m=(
            math.hypot(fb["east_m"] - truth.final_en_m[0], fb["north_m"] - truth.final_en_m[1]) if truth else None
        ),
        extra={"acomms": agent["acomms"], "runtime": runtime},
    )


def _maps(cfg: Config, name: str, out: Path, agent: Mapping[str, Any], v: VehicleResult, truth: _Truth | None) -> VehicleMaps:
    with np.load(out / f"agent_{name}_coverage.npz") as z:
        prob = z["prob_covered"]
    return VehicleMaps(
        name=name,
        title=f"{cfg.mission.planner} planner (fleet up)",
        polygon=tuple(cfg.vehicles[name].polygon),
        cell_m=cfg.coverage.cell_m,
        prob_covered=prob,
        estimate=v.estimate,
        truth_confidence=truth.confidence if truth is not None else None,
        truth=v.truth,
        true_track=truth.track if truth is not None else _NO_TRACK,
        estimated_track=np.array(agent["est_track"], dtype=np.float64).reshape(-1, 2),
        planned=agent["planned"],
        gps_fixes=np.array(agent["fixes"], dtype=np.float64).reshape(-1, 2),
    )


def accounting(traffic: Mapping[str, Any], agents: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Every transmission the agents made and every copy the channel made, each in exactly one place.

    Per sender: ``attempted`` = ``published`` (to the channel) + the refusals at the agent (``no_router``:
    no router to take it; ``late``: a slot long past, met while catching up); of the published ones, the
    emulator ``seen`` (accepted or refused, by its own reasons) and ``unreported`` (lost with an emulator
    that crashed before it counted them). Copies: ``sent = delivered + range_only + partial + dropped (by
    reason, with emulator_down) + pending``. ``balanced`` says both hold and that the emulator never saw
    more than was published.
    """
    by: dict[str, Any] = {}
    ok = True
    for name, counts in agents.items():
        seen = int(traffic.get("transmitted_by", {}).get(name, 0)) + sum(
            traffic.get("refused_by", {}).get(name, {}).values())
        published = int(counts.get("tx_published", 0))
        refused_here = {"no_router": int(counts.get("tx_no_router", 0)), "late": int(counts.get("tx_late", 0))}
        row = {"attempted": published + sum(refused_here.values()), "published": published,
               "refused_at_agent": refused_here, "seen_by_emulator": seen, "unreported": max(0, published - seen)}
        ok &= seen <= published
        by[name] = row
    copies = (traffic["delivered"] + traffic["range_only"] + traffic["partial"] + sum(traffic["dropped"].values())
              + traffic["pending"])
    ok &= copies == traffic["sent"]
    refused = dict(traffic.get("refused", {}))
    for row in by.values():
        for reason, n in row["refused_at_agent"].items():
            refused[f"agent_{reason}"] = refused.get(f"agent_{reason}", 0) + n
    return {
        "attempted": sum(r["attempted"] for r in by.values()),
        "transmitted": traffic["transmitted"],
        "refused": refused,
        "unreported": sum(r["unreported"] for r in by.values()),
        "copies_sent": traffic["sent"],
        "copies_accounted": copies,
        "by_sender": by,
        "balanced": bool(ok),
    }


def merge_results(
    cfg: Config, out: Path, *, pictures: bool = True, restarts: Mapping[str, int] | None = None
) -> MissionResult:
    """``out/result.json`` of a distributed run from the pieces' files in ``out`` (and the pictures)."""
    sim = _load_json(out / "sim.json") or {"vehicles": {}}
    traffic = _load_json(out / "traffic.json")
    vehicles: dict[str, VehicleResult] = {}
    missing: list[str] = []
    for name, vc in cfg.vehicles.items():
        agent = _load_json(out / f"agent_{name}.json")
        if agent is None:
            missing.append(name)
            continue
        truth = _sim_truth(out, name, sim)
        if truth is None and vc.driver == "mavlink":
            truth = _mavsim_truth(cfg, name, out, agent)
        vehicles[name] = v = _vehicle(cfg, name, agent, truth, sim)
        if pictures:
            write_vehicle_pictures(out, _maps(cfg, name, out, agent, v, truth))
    distributed: dict[str, Any] = {"time_scale": cfg.runtime.time_scale, "missing_vehicles": missing}
    if restarts is not None:
        distributed["restarts"] = dict(restarts)
    tr = dict(traffic["traffic"]) if traffic is not None else None
    if tr is not None:
        counts = {n: v.extra.get("runtime", {}).get("counts", {}) for n, v in vehicles.items()}
        tr["accounting"] = accounting(tr, counts)
    result = MissionResult.for_mission(
        cfg, vehicles, distributed=distributed, traffic=tr,
        emulator=traffic.get("router", {}) if traffic is not None else None,
    )
    result.write(out / "result.json")
    return result


def _by_reason(counts: Mapping[str, int]) -> str:
    return f"{sum(counts.values())} ({', '.join(f'{k} {n}' for k, n in counts.items()) or 'none'})"


def traffic_line(tr: Mapping[str, Any]) -> str:
    """The channel's traffic in one line: refusals always shown (a packet that never left counts too)."""
    return (
        f"traffic: {tr['transmitted']} transmissions, refused {_by_reason(tr.get('refused', {}))}; "
        f"{tr['sent']} copies: delivered {tr['delivered']}, range only {tr['range_only']}, partial {tr['partial']}, "
        f"dropped {_by_reason(tr['dropped'])}"
    )


def accounting_line(acc: Mapping[str, Any]) -> str:
    """The accounting in one line: every transmission and copy in one place, or what does not add up."""
    here = {k: v for k, v in acc["refused"].items() if k.startswith("agent_") and v}
    return (
        f"accounting: {acc['attempted']} transmissions attempted = {acc['transmitted']} on the water + "
        f"{sum(v for k, v in acc['refused'].items() if not k.startswith('agent_'))} refused by the channel + "
        f"{sum(here.values())} refused at the agents ({', '.join(f'{k[6:]} {v}' for k, v in here.items()) or 'none'})"
        f" + {acc['unreported']} lost with the emulator; {'balanced' if acc['balanced'] else 'NOT balanced'}"
    )


def print_summary(result: MissionResult, out: Path) -> None:
    """One line per vehicle, the traffic, and where the results are."""
    for name, v in result.vehicles.items():
        t = v.truth
        truth_text = f"truth covered {t.fraction_covered:.3f} (mean {t.mean_confidence:.3f})" if t else "no truth"
        acomms = v.extra.get("acomms", {})
        print(
            f"{name}: path {v.path_length_m:.0f} m, {v.duration_s:.0f} s; estimate covered "
            f"{v.estimate.fraction_covered:.3f}; {truth_text}; complete: {v.complete}; "
            f"GPS fixes {v.core.get('gps_fixes', 0)}; acomms sent {acomms.get('sent', 0)} received "
            f"{acomms.get('received', 0)}"
        )
    if result.traffic is not None:
        print(traffic_line(result.traffic))
        acc = result.traffic.get("accounting")
        if acc is not None:
            print(accounting_line(acc))
    print(f"results: {out / 'result.json'}")
