"""The shoreside telemetry of one vehicle, built from its core: map image, pose graph, plan and status.

Pure functions of a :class:`~vehicle_agent.agent_core.VehicleCore` (no I/O, no clock); the agent process
publishes what they return at its ``[runtime]`` rates, and the synthetic fleet of the dashboard's tests
uses the same builders. Frames: the fleet's local frame, x east, y north; headings counter-clockwise
from east. Images are ``(rows, cols)`` uint8 with row 0 south, as :class:`~fleet.wire.messages.MapImage`
documents.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import MapImage, Plan, PoseGraph, Status

if TYPE_CHECKING:  # the core (and GTSAM) is loaded by whoever built it
    from vehicle_agent.agent_core import VehicleCore

__all__ = ["map_image", "plan", "pose_graph", "range_fates", "status", "to_u8"]


def to_u8(grid: npt.ArrayLike, lo: float = 0.0, hi: float = 1.0) -> npt.NDArray[np.uint8]:
    """An ``(nx, ny)`` grid indexed ``[east, north]`` as a ``(rows, cols)`` uint8 image, row 0 south.

    Values are scaled from ``[lo, hi]`` to 0-255 (clipped, rounded); NaN becomes 0.
    """
    g = np.nan_to_num(np.asarray(grid, dtype=np.float32), nan=lo)
    scaled = np.clip((g - lo) / (hi - lo), 0.0, 1.0) * 255.0 + 0.5
    return np.ascontiguousarray(scaled.astype(np.uint8).T)


def map_image(core: VehicleCore) -> MapImage:
    """The coverage map: P(W >= w_th) and the mean confidence E[W] (0.5-1 scaled to 0-255) per cell."""
    cmap = core.coverage
    ws = cmap.workspace
    e0, _e1, n0, _n1 = ws.bounds_m
    m = cmap.metrics()
    return MapImage(
        vehicle=core.name,
        t_s=core.t_s,
        origin_east_m=e0,
        origin_north_m=n0,
        cell_m=ws.cell_m,
        image=to_u8(cmap.prob_covered_grid),
        covered_fraction=m.fraction_covered,
        mean_confidence=m.mean_confidence,
        mean_image=to_u8(cmap.mean_confidence_grid, 0.5, 1.0),
    )


def range_fates(
    core: VehicleCore, ranges: npt.NDArray[np.float64]
) -> tuple[Literal["delivered", "acknowledged"], ...]:
    """The fate of each range factor ``[own_t_s, teammate_t_s, range_m]`` (see ``PoseGraph.range_fates``).

    A range is taken at a transmission's start: at one of the teammate's TDMA slots when this vehicle
    measured it from the teammate's packet, at one of this vehicle's slots when the teammate measured it
    from this vehicle's packet and reported it back.
    """
    if core.coop is None:
        return ()
    sched = core.coop.schedule
    out: list[Literal["delivered", "acknowledged"]] = []
    for row in ranges:
        slot = sched.slot_at(float(row[1]))
        out.append("acknowledged" if slot is not None and sched.owner(slot) == core.name else "delivered")
    return tuple(out)


def pose_graph(core: VehicleCore, *, max_poses: int | None = None) -> PoseGraph:
    """The sliding window (own poses, 2-D covariances, t_sw) and the local multi-vehicle graph.

    Args:
        core: The vehicle.
        max_poses: At most this many own poses, evenly spaced, the window start and the newest included
            (None: every pose of the window).
    """
    sm = core.estimator.smoother
    ks: npt.NDArray[np.int64] = np.arange(sm.window_start, sm.num_keyframes, dtype=np.int64)
    if max_poses is not None and len(ks) > max_poses:
        ks = np.unique(np.linspace(ks[0], ks[-1], max(2, max_poses)).round().astype(np.int64))
    beliefs = [sm.belief(int(k)) for k in ks]
    names, mate_poses, rnames, ranges = core.teammate_graph()
    tp = np.array(mate_poses, dtype=np.float64).reshape(-1, 4)
    rng = np.array(ranges, dtype=np.float64).reshape(-1, 3)
    present = {(n, float(t)) for n, t in zip(names, tp[:, 0], strict=True)}
    odo_names: list[str] = []
    odo: list[tuple[float, float]] = []
    if core.coop is not None:
        for n, (t_a, t_b) in zip(*core.coop.segments(), strict=True):
            if (n, t_a) in present and (n, t_b) in present:  # both ends still in the graph
                odo_names.append(n)
                odo.append((t_a, t_b))
    return PoseGraph(
        vehicle=core.name,
        t_s=core.t_s,
        times_s=np.array([b.t_s for b in beliefs], dtype=np.float64),
        poses=np.array([(b.east_m, b.north_m, b.yaw_rad) for b in beliefs], dtype=np.float64).reshape(-1, 3),
        cov_xy_m2=np.array([b.cov_en_m2 for b in beliefs], dtype=np.float32).reshape(-1, 2, 2),
        teammates=tuple(names),
        teammate_poses=tp,
        ranges=rng,
        range_teammates=tuple(rnames),
        t_sw_s=beliefs[0].t_s if beliefs else 0.0,
        odometry=np.array(odo, dtype=np.float64).reshape(-1, 2),
        odometry_teammates=tuple(odo_names),
        range_fates=range_fates(core, rng),
    )


def plan(core: VehicleCore) -> Plan:
    """Every planned leg (flown, current, projected) one after the other, where each starts, the current one."""
    legs = core.planned_polylines()
    starts = np.cumsum([0, *(len(leg) for leg in legs[:-1])], dtype=np.int64) if legs else np.zeros(0, np.int64)
    pts = [p for leg in legs for p in leg]
    out = core.last_output
    return Plan(
        vehicle=core.name,
        t_s=core.t_s,
        planner=core.cfg.mission.planner,
        waypoints=np.array(pts, dtype=np.float64).reshape(-1, 2),
        track_index=out.leg_index if out is not None else -1,
        spacing_m=float(core.planner.spacing_m or 0.0),
        leg_starts=np.asarray(starts, dtype=np.int64),
    )


def status(
    core: VehicleCore,
    *,
    done: bool | None = None,
    acomms_sent: int | None = None,
    acomms_received: int | None = None,
    router_connected: bool = True,
) -> Status:
    """The vehicle's mode, estimate, progress and whether its sonar records over the next interval.

    Args:
        core: The vehicle.
        done: The survey is over (None: ``core.done``).
        acomms_sent, acomms_received: Packets on the water and arrivals (None: the core's own counts).
        router_connected: Whether the agent's session reaches its router.
    """
    b = core.belief()
    out = core.last_output
    m = core.coverage.metrics()
    finished = core.done if done is None else done
    acomms = core.acomms_summary()
    return Status(
        vehicle=core.name,
        t_s=core.t_s,
        mode="done" if finished else (str(out.phase) if out is not None else "start"),
        east_m=b.east_m,
        north_m=b.north_m,
        heading_rad=b.yaw_rad,
        cov_xy_m2=np.array(b.cov_en_m2, dtype=np.float64).reshape(2, 2),
        path_length_m=core.est_path_m,
        covered_fraction=m.fraction_covered,
        acomms_sent=int(acomms["sent"]) if acomms_sent is None else acomms_sent,
        acomms_received=int(acomms["received"]) if acomms_received is None else acomms_received,
        router_connected=router_connected,
        done=finished,
        recording=bool(out.recording) if out is not None and not finished else False,
    )
