"""PNG pictures of a mission's coverage maps and tracks (matplotlib, off-screen)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

from fleet.results import VehicleMaps
from vehicle_agent.workspace import Workspace

__all__ = ["save_map_png", "save_tracks_png", "write_vehicle_pictures"]


def save_map_png(
    grid: npt.NDArray[np.floating],
    workspace: Workspace,
    path: str | Path,
    *,
    title: str,
    label: str,
    vmin: float = 0.5,
    vmax: float = 1.0,
    track: npt.NDArray[np.float64] | None = None,
) -> None:
    """Draw an (nx, ny) grid over the workspace box, east to the right, north up."""
    e0, e1, n0, n1 = workspace.bounds_m
    masked = np.ma.masked_where(~workspace.mask, grid)
    fig, ax = plt.subplots(figsize=(5.5, 6.0), dpi=110)
    im = ax.imshow(masked.T, origin="lower", extent=(e0, e1, n0, n1), vmin=vmin, vmax=vmax, cmap="viridis")
    if track is not None and len(track):
        ax.plot(track[:, 0], track[:, 1], color="white", lw=0.6, alpha=0.8)
    poly = np.array((*workspace.polygon, workspace.polygon[0]))
    ax.plot(poly[:, 0], poly[:, 1], color="black", lw=1.0)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def save_tracks_png(
    workspace: Workspace,
    path: str | Path,
    *,
    true_track: npt.NDArray[np.float64],
    estimated_track: npt.NDArray[np.float64],
    planned: Sequence[Sequence[tuple[float, float]]],
    gps_fixes: npt.NDArray[np.float64] | None = None,
    title: str = "",
) -> None:
    """True (blue), estimated (red) and planned (magenta dashed polylines) tracks over the workspace."""
    fig, ax = plt.subplots(figsize=(6.0, 6.5), dpi=110)
    poly = np.array((*workspace.polygon, workspace.polygon[0]))
    ax.fill(poly[:, 0], poly[:, 1], color="#f5e9a8", zorder=0)
    ax.plot(poly[:, 0], poly[:, 1], color="black", lw=1.0)
    for i, leg in enumerate(planned):
        pts = np.asarray(leg, dtype=np.float64)
        ax.plot(pts[:, 0], pts[:, 1], "--", color="magenta", lw=0.9, label="planned" if i == 0 else None)
    if len(true_track):
        ax.plot(true_track[:, 0], true_track[:, 1], color="tab:blue", lw=0.9, label="true")
    if len(estimated_track):
        ax.plot(estimated_track[:, 0], estimated_track[:, 1], color="tab:red", lw=0.9, label="estimated")
    if gps_fixes is not None and len(gps_fixes):
        ax.plot(gps_fixes[:, 0], gps_fixes[:, 1], "k+", ms=5, label="GPS fix")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_vehicle_pictures(out: Path, maps: VehicleMaps) -> list[Path]:
    """The pictures of one vehicle into ``out``: its estimated map, the true map (when known) and the tracks.

    The one writer of a mission's pictures (``fleet run`` and ``fleet up`` alike). Returns the files written.
    """
    ws = Workspace.from_polygon(maps.polygon, maps.cell_m)
    name, est = maps.name, maps.estimate
    paths = [out / f"{name}_estimate_coverage.png"]
    save_map_png(
        maps.prob_covered, ws, paths[-1], vmin=0.0, vmax=1.0,
        title=f"{name} estimated P(W ≥ w_th): covered {est.fraction_covered:.3f}, mean conf {est.mean_confidence:.3f}",
        label="P(W ≥ w_th)",
    )
    if maps.truth_confidence is not None and maps.truth is not None:
        t = maps.truth
        paths.append(out / f"{name}_truth_coverage.png")
        save_map_png(
            maps.truth_confidence, ws, paths[-1],
            title=f"{name} ground truth: covered {t.fraction_covered:.3f}, mean conf {t.mean_confidence:.3f}",
            label="true confidence",
        )
    paths.append(out / f"{name}_tracks.png")
    save_tracks_png(
        ws, paths[-1], true_track=maps.true_track, estimated_track=maps.estimated_track, planned=maps.planned,
        gps_fixes=maps.gps_fixes if len(maps.gps_fixes) else None, title=f"{name}: {maps.title}",
    )
    return paths
