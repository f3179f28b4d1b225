"""The fleet's messages as Foxglove's well-known messages (JSON encoding), for recordings that Foxglove shows.

Foxglove's JSON Schemas are vendored unchanged in ``fleet/schemas/foxglove/`` (MIT, Foxglove Technologies
Inc; ``SOURCE.txt`` names the repository and commit); :func:`schema` loads one by name. Everything is in
one frame, ``map``: the fleet's local frame, x east, y north (ENU), so Foxglove needs no transform. Yaw
(``heading_rad`` of the fleet's messages) is counter-clockwise from east, which is ENU yaw: the
quaternion is ``(0, 0, sin(yaw/2), cos(yaw/2))``. Times are ``{sec, nsec}`` of the log time the caller
gives (the recording uses the mission epoch plus mission time).

What becomes what:

* :class:`~fleet.wire.messages.MapImage` -> ``foxglove.Grid`` with two uint8 fields, ``p_covered``
  (P(W >= w_th), 0-255) and ``mean_confidence`` ((E[W] - 0.5) / 0.5, 0-255), row 0 south at the map's
  south-west corner (a MapImage's layout, so nothing is flipped);
* :class:`~fleet.wire.messages.PoseGraph` -> ``foxglove.PosesInFrame`` (the smoothed trajectory) and a
  ``foxglove.SceneUpdate`` (the trajectory as a line strip, teammates' poses as spheres, range factors
  and teammates' odometry factors as line lists);
* :class:`~fleet.wire.messages.Plan` -> ``foxglove.SceneUpdate`` (one line strip per planned leg);
* :class:`~fleet.wire.messages.Status` and :class:`~fleet.wire.messages.Truth` -> ``foxglove.PoseInFrame``;
* :class:`~fleet.wire.messages.PacketEvent` and :class:`~fleet.wire.messages.FaultsApplied` ->
  ``foxglove.Log`` lines (the events themselves are on their own channel too, JSON with their own schema).

Pure: no I/O but reading the vendored schema files.
"""

from __future__ import annotations

import base64
import itertools
import json
import math
from functools import cache
from pathlib import Path
from typing import Any, Final

import numpy as np

from fleet.wire.messages import FaultsApplied, MapImage, PacketEvent, Plan, PoseGraph, Status, Truth

__all__ = ["FRAME", "NAMES", "grid", "log", "plan_scene", "pose", "pose_graph_scene", "poses", "schema", "stamp"]

FRAME: Final = "map"
SCHEMA_DIR: Final = Path(__file__).resolve().parent / "schemas" / "foxglove"
NAMES: Final = ("Grid", "PosesInFrame", "PoseInFrame", "SceneUpdate", "Log")
_UINT8: Final = 1
_LINE_STRIP, _LINE_LIST = 0, 2
_LOG_INFO, _LOG_WARNING = 2, 3


@cache
def _schema_text(name: str) -> str:
    return (SCHEMA_DIR / f"{name}.json").read_text()


def schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON Schema ``name`` (``"Grid"``: ``foxglove.Grid``), as vendored."""
    out: dict[str, Any] = json.loads(_schema_text(name))
    return out


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove's ``time`` from nanoseconds."""
    t_ns = max(0, int(t_ns))
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _quat(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw_rad / 2.0), "w": math.cos(yaw_rad / 2.0)}


def _pose(east_m: float, north_m: float, yaw_rad: float = 0.0, z_m: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": float(east_m), "y": float(north_m), "z": float(z_m)}, "orientation": _quat(yaw_rad)}


def grid(msg: MapImage, t_ns: int) -> dict[str, Any]:
    """A coverage map as ``foxglove.Grid`` (two uint8 fields per cell, row 0 south)."""
    rows, cols = msg.image.shape
    cells = np.zeros((rows, cols, 2), dtype=np.uint8)
    cells[:, :, 0] = msg.image
    if msg.mean_image.shape == msg.image.shape:
        cells[:, :, 1] = msg.mean_image
    return {
        "timestamp": stamp(t_ns), "frame_id": FRAME, "pose": _pose(msg.origin_east_m, msg.origin_north_m),
        "column_count": int(cols), "cell_size": {"x": msg.cell_m, "y": msg.cell_m},
        "row_stride": int(cols) * 2, "cell_stride": 2,
        "fields": [{"name": "p_covered", "offset": 0, "type": _UINT8},
                   {"name": "mean_confidence", "offset": 1, "type": _UINT8}],
        "data": base64.b64encode(cells.tobytes()).decode("ascii"),
    }


def poses(msg: PoseGraph, t_ns: int) -> dict[str, Any]:
    """The smoothed trajectory as ``foxglove.PosesInFrame``."""
    return {"timestamp": stamp(t_ns), "frame_id": FRAME,
            "poses": [_pose(e, n, h) for e, n, h in np.asarray(msg.poses, dtype=np.float64).reshape(-1, 3)]}


def pose(east_m: float, north_m: float, yaw_rad: float, t_ns: int, *, z_m: float = 0.0) -> dict[str, Any]:
    """One pose as ``foxglove.PoseInFrame`` (z up: pass minus the depth to draw a vehicle below the map)."""
    return {"timestamp": stamp(t_ns), "frame_id": FRAME, "pose": _pose(east_m, north_m, yaw_rad, z_m)}


def status_pose(msg: Status, t_ns: int) -> dict[str, Any]:
    return pose(msg.east_m, msg.north_m, msg.heading_rad, t_ns)


def truth_pose(msg: Truth, t_ns: int) -> dict[str, Any]:
    return pose(msg.east_m, msg.north_m, msg.heading_rad, t_ns)


def _line(kind: int, points: list[tuple[float, float]], rgba: tuple[float, float, float, float],
          thickness: float) -> dict[str, Any]:
    return {"type": kind, "pose": _pose(0.0, 0.0), "thickness": thickness, "scale_invariant": True,
            "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points],
            "color": dict(zip("rgba", rgba, strict=True)), "colors": [], "indices": []}


def _entity(entity_id: str, t_ns: int, *, lines: list[dict[str, Any]],
            spheres: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "frame_id": FRAME, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": spheres or [],
            "cylinders": [], "lines": lines, "triangles": [], "texts": [], "models": []}


def _nearest(times: np.ndarray, xy: np.ndarray, t_s: float) -> tuple[float, float] | None:
    if times.size == 0:
        return None
    i = int(np.argmin(np.abs(times - t_s)))
    return float(xy[i, 0]), float(xy[i, 1])


def pose_graph_scene(msg: PoseGraph, t_ns: int) -> dict[str, Any]:
    """The multi-vehicle pose graph as ``foxglove.SceneUpdate``: one entity per vehicle (``<name>/pose_graph``),
    replaced by each newer message."""
    own = np.asarray(msg.poses, dtype=np.float64).reshape(-1, 3)
    mates = np.asarray(msg.teammate_poses, dtype=np.float64).reshape(-1, 4)
    lines = [_line(_LINE_STRIP, [(e, n) for e, n, _ in own], (0.2, 0.6, 1.0, 1.0), 2.0)]
    ranges: list[tuple[float, float]] = []
    times = np.asarray(msg.times_s, dtype=np.float64).reshape(-1)
    for (t_own, t_mate, _r), mate in zip(np.asarray(msg.ranges).reshape(-1, 3), msg.range_teammates, strict=False):
        a = _nearest(times, own[:, :2], float(t_own))
        rows = mates[[i for i, n in enumerate(msg.teammates) if n == mate]]
        b = _nearest(rows[:, 0], rows[:, 1:3], float(t_mate)) if rows.size else None
        if a is not None and b is not None:
            ranges += [a, b]
    lines.append(_line(_LINE_LIST, ranges, (1.0, 0.5, 0.0, 0.8), 1.0))
    odo: list[tuple[float, float]] = []
    for (t_a, t_b), mate in zip(np.asarray(msg.odometry).reshape(-1, 2), msg.odometry_teammates, strict=False):
        rows = mates[[i for i, n in enumerate(msg.teammates) if n == mate]]
        a = _nearest(rows[:, 0], rows[:, 1:3], float(t_a)) if rows.size else None
        b = _nearest(rows[:, 0], rows[:, 1:3], float(t_b)) if rows.size else None
        if a is not None and b is not None:
            odo += [a, b]
    lines.append(_line(_LINE_LIST, odo, (0.6, 0.9, 0.3, 0.9), 1.5))
    spheres = [{"pose": _pose(e, n), "size": {"x": 1.5, "y": 1.5, "z": 1.5},
                "color": {"r": 0.9, "g": 0.3, "b": 0.9, "a": 0.9}} for _, e, n, _h in mates]
    return {"deletions": [], "entities": [_entity(f"{msg.vehicle}/pose_graph", t_ns, lines=lines, spheres=spheres)]}


def plan_scene(msg: Plan, t_ns: int) -> dict[str, Any]:
    """The planned legs as ``foxglove.SceneUpdate`` (entity ``<name>/plan``)."""
    wp = np.asarray(msg.waypoints, dtype=np.float64).reshape(-1, 2)
    starts = [int(i) for i in np.asarray(msg.leg_starts).reshape(-1)] or [0]
    bounds = [*starts, len(wp)]
    lines = [_line(_LINE_STRIP, [(float(e), float(n)) for e, n in wp[a:b]],
                   (1.0, 0.2, 1.0, 1.0 if i == msg.track_index else 0.5), 1.5)
             for i, (a, b) in enumerate(itertools.pairwise(bounds)) if b - a >= 2]
    return {"deletions": [], "entities": [_entity(f"{msg.vehicle}/plan", t_ns, lines=lines)]}


def log(text: str, t_ns: int, *, name: str, warning: bool = False) -> dict[str, Any]:
    """One line as ``foxglove.Log``."""
    return {"timestamp": stamp(t_ns), "level": _LOG_WARNING if warning else _LOG_INFO, "message": text,
            "name": name, "file": "", "line": 0}


def packet_log(ev: PacketEvent, t_ns: int) -> dict[str, Any]:
    """An acoustic event as a log line (``auv1 -> auv2: dropped (bernoulli)``)."""
    who = ev.sender if ev.receiver is None else f"{ev.sender} -> {ev.receiver}"
    text = f"{who}: {ev.kind} {ev.fate}" + (f" ({ev.reason})" if ev.reason else "") + f", packet {ev.packet_id}"
    return log(text, t_ns, name="acoustic", warning=ev.fate in ("refused", "dropped"))


def faults_log(msg: FaultsApplied, t_ns: int) -> dict[str, Any]:
    active = "; ".join(
        ("every link" if f.link is None else "-".join(f.link))
        + (f" loss {f.loss.kind} {dict(f.loss.params)}" if f.loss is not None else "")
        + (" blackout" if f.blackout else "") + (f" rate {f.rate}" if f.rate is not None else "")
        + (f" range limit {f.range_limit_m:g} m" if f.range_limit_m is not None else "")
        for f in msg.active) or "none"
    text = f"faults {'applied' if msg.ok else 'refused: ' + str(msg.error)}; active: {active}"
    return log(text, t_ns, name="faults", warning=not msg.ok)
