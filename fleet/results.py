"""A mission's results: the record behind ``result.json``, frozen, with its one writer.

``fleet run`` (the in-process runner) and ``fleet up`` (the distributed runtime) build the same record and
write it with :meth:`MissionResult.write`; nothing else writes ``result.json``. The JSON keeps the order
of the fields below; a vehicle's entry is::

    path_length_m, duration_s, complete, estimate, truth, <core counters>, final_position_error_m, <extra>

where the core counters are the estimator's own (``cells``, ``gps_fixes``, ``final_cov_trace_m2``,
``tracks``, ``last_spacing_m``, ``global_updates``, ``recorded_keyframes``, ``max_window_keyframes``,
``rejected``, ...) and the extra fields depend on where the mission ran (``nees`` in simulation, ``acomms``
in a team, ``runtime`` for a distributed run, ``history`` on request).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.config import Config

__all__ = ["CoverageFigures", "MissionResult", "VehicleMaps", "VehicleResult"]


@dataclass(frozen=True, kw_only=True, slots=True)
class CoverageFigures:
    """Coverage of one map over the workspace's cells.

    Attributes:
        fraction_covered: fraction of cells covered (estimate: P(W >= w_th) >= P2; truth: confidence >= w_th).
        mean_confidence: grid mean of each cell's mean confidence (the paper's Table 1 figure).
    """

    fraction_covered: float
    mean_confidence: float

    def __post_init__(self) -> None:
        for name in ("fraction_covered", "mean_confidence"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")

    def as_dict(self) -> dict[str, float]:
        return {"fraction_covered": self.fraction_covered, "mean_confidence": self.mean_confidence}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CoverageFigures:
        return cls(fraction_covered=float(d["fraction_covered"]), mean_confidence=float(d["mean_confidence"]))


@dataclass(frozen=True, kw_only=True, slots=True)
class VehicleResult:
    """One vehicle's results.

    Attributes:
        path_length_m: distance travelled (the true track in simulation, else the estimated one), m.
        duration_s: mission time at the end of the survey, s.
        complete: the estimator's own verdict (more than P1 of the cells covered by its map).
        estimate: coverage of the vehicle's own map.
        truth: coverage of the true track through the sensor curve; None for a real vehicle.
        final_position_error_m: distance of the final estimate from the truth; None without truth.
        core: the estimator's counters, as :meth:`~vehicle_agent.agent_core.VehicleCore.summary` gives them
            (without ``duration_s``, ``complete`` and ``estimate``).
        extra: fields that depend on where the mission ran (``nees``, ``acomms``, ``runtime``, ``history``).
    """

    path_length_m: float
    duration_s: float
    complete: bool
    estimate: CoverageFigures
    truth: CoverageFigures | None
    final_position_error_m: float | None
    core: Mapping[str, Any] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_core(
        cls,
        summary: Mapping[str, Any],
        *,
        path_length_m: float,
        truth: CoverageFigures | None,
        final_position_error_m: float | None,
        extra: Mapping[str, Any] | None = None,
    ) -> VehicleResult:
        """The record from a core's ``summary()`` (its ``duration_s``, ``complete`` and ``estimate``)."""
        core = dict(summary)
        return cls(
            path_length_m=float(path_length_m),
            duration_s=float(core.pop("duration_s")),
            complete=bool(core.pop("complete")),
            estimate=CoverageFigures.from_dict(core.pop("estimate")),
            truth=truth,
            final_position_error_m=final_position_error_m,
            core=core,
            extra=dict(extra or {}),
        )

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "path_length_m": self.path_length_m,
            "duration_s": self.duration_s,
            "complete": self.complete,
            "estimate": self.estimate.as_dict(),
            "truth": self.truth.as_dict() if self.truth is not None else None,
        }
        out.update(self.core)
        out["final_position_error_m"] = self.final_position_error_m
        out.update(self.extra)
        return out


@dataclass(frozen=True, kw_only=True, slots=True)
class MissionResult:
    """A mission's results: what it was, each vehicle's record, and the channel's traffic.

    Attributes:
        mission, planner, seed, pass_credit: from the config.
        criterion: the completion criterion ``{"w_th", "p1", "p2"}``.
        comms: whether the vehicles talked (a team with ``channel.comms``).
        vehicles: each vehicle's record, in the config's order.
        traffic: the channel's counters (``sent``, ``delivered``, ``dropped`` by reason, per link), or None.
        distributed: for ``fleet up``: ``time_scale``, ``missing_vehicles``, ``restarts``; else None.
        emulator: for ``fleet up``: the emulator process's own counters; else None.
    """

    mission: str
    planner: str
    seed: int
    pass_credit: str
    criterion: Mapping[str, float]
    comms: bool
    vehicles: Mapping[str, VehicleResult]
    traffic: Mapping[str, Any] | None = None
    distributed: Mapping[str, Any] | None = None
    emulator: Mapping[str, Any] | None = None

    @classmethod
    def for_mission(
        cls,
        cfg: Config,
        vehicles: Mapping[str, VehicleResult],
        *,
        traffic: Mapping[str, Any] | None = None,
        distributed: Mapping[str, Any] | None = None,
        emulator: Mapping[str, Any] | None = None,
    ) -> MissionResult:
        """The record of a mission run from ``cfg``."""
        return cls(
            mission=cfg.mission.name,
            planner=cfg.mission.planner,
            seed=cfg.mission.seed,
            pass_credit=cfg.coverage.pass_credit,
            criterion={"w_th": cfg.coverage.w_th, "p1": cfg.coverage.p1, "p2": cfg.coverage.p2},
            comms=bool(len(cfg.vehicles) > 1 and cfg.channel.comms),
            vehicles=dict(vehicles),
            traffic=traffic,
            distributed=distributed,
            emulator=emulator,
        )

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "mission": self.mission,
            "planner": self.planner,
            "seed": self.seed,
            "pass_credit": self.pass_credit,
            "criterion": dict(self.criterion),
            "comms": self.comms,
        }
        if self.distributed is not None:
            out["distributed"] = dict(self.distributed)
        out["vehicles"] = {name: v.as_dict() for name, v in self.vehicles.items()}
        if self.traffic is not None:
            out["traffic"] = dict(self.traffic)
        if self.emulator is not None:
            out["emulator"] = dict(self.emulator)
        return out

    def write(self, path: Path) -> Path:
        """Write ``result.json`` (``path`` is the file); the one writer of it."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.as_dict(), indent=2) + "\n")
        tmp.replace(path)  # a reader never sees half a file
        return path


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class VehicleMaps:
    """What the pictures of one vehicle show (plain arrays; :mod:`commands.pictures` draws them).

    Attributes:
        name: the vehicle.
        title: what ran (for example ``adaptive planner``), in every picture's title.
        polygon: the vehicle's workspace, (east, north) vertices, m.
        cell_m: the map's cell size, m.
        prob_covered: (nx, ny) P(W >= w_th) of the vehicle's own map over the workspace's cell box.
        estimate: coverage of that map.
        truth_confidence: (nx, ny) true confidence, or None without truth.
        truth: coverage of the true map, or None.
        true_track: (n, 2) true positions (east, north), m; empty without truth.
        estimated_track: (m, 2) estimated positions, m.
        planned: every planned leg as a polyline of (east, north) points.
        gps_fixes: (k, 2) positions of the GPS fixes taken, m.
    """

    name: str
    title: str
    polygon: tuple[tuple[float, float], ...]
    cell_m: float
    prob_covered: npt.NDArray[np.floating]
    estimate: CoverageFigures
    truth_confidence: npt.NDArray[np.floating] | None
    truth: CoverageFigures | None
    true_track: npt.NDArray[np.float64]
    estimated_track: npt.NDArray[np.float64]
    planned: Sequence[Sequence[tuple[float, float]]]
    gps_fixes: npt.NDArray[np.float64]
