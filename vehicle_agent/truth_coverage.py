"""Ground-truth coverage: the true track through the sensor curve, with no uncertainty.

A cell's true confidence is the MAX over the readings that saw it of P(|y|) at its true cross-track range;
it counts as covered when that reaches w_th. The swept area between poses is filled as in the estimated
map (:func:`vehicle_agent.swath.segment_cells`), so truth and estimate differ only by the poses used.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vehicle_agent.beliefs import PoseBelief
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.swath import segment_cells
from vehicle_agent.workspace import Workspace

__all__ = ["TruthCoverage"]

_ZERO_COV = np.zeros((2, 2))


class TruthCoverage:
    """Dense (nx, ny) float32 grid of true confidence over the workspace box."""

    def __init__(self, curve: SensorCurve, workspace: Workspace, w_th: float) -> None:
        self.curve = curve
        self.workspace = workspace
        self.w_th = w_th
        self.confidence: npt.NDArray[np.float32] = np.full(workspace.shape, 0.5, dtype=np.float32)
        self._reach = curve.max_range_m + 1.0

    def record_segment(self, east0: float, north0: float, yaw0: float, east1: float, north1: float, yaw1: float) -> None:
        """The sonar recorded between two true poses."""
        b0 = PoseBelief(0.0, east0, north0, yaw0, _ZERO_COV)
        b1 = PoseBelief(0.0, east1, north1, yaw1, _ZERO_COV)
        cells = segment_cells(b0, b1, cell_m=self.workspace.cell_m, reach_m=self._reach)
        gx = cells.ix - self.workspace.ix0
        gy = cells.iy - self.workspace.iy0
        nx, ny = self.workspace.shape
        inw = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
        if not np.any(inw):
            return
        gx, gy = gx[inw], gy[inw]
        conf = self.curve(cells.mu_y_m[inw]).astype(np.float32)
        np.maximum.at(self.confidence, (gx, gy), conf)

    def covered_grid(self) -> npt.NDArray[np.bool_]:
        return self.confidence >= np.float32(self.w_th) - np.float32(1e-6)

    def fraction_covered(self) -> float:
        m = self.workspace.mask
        return float(self.covered_grid()[m].mean())

    def mean_confidence(self) -> float:
        m = self.workspace.mask
        return float(self.confidence[m].astype(np.float64).mean())
