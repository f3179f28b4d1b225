"""Ground-truth coverage: the true track through the sensor curve, with no uncertainty.

A cell's true confidence is the MAX over the readings that saw it of P(|y|) at its true cross-track range;
it counts as covered when that reaches w_th. The swept area between poses is filled as in the estimated
map (:func:`vehicle_agent.swath.segment_cells`), so truth and estimate differ only by the poses used; a
compiled kernel (:func:`vehicle_agent.coverage_kernels.truth_segment`) does it, a segment a call.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vehicle_agent.coverage_kernels import truth_segment
from vehicle_agent.sensor_curve import SensorCurve
from vehicle_agent.workspace import Workspace

__all__ = ["TruthCoverage"]


class TruthCoverage:
    """Dense (nx, ny) float32 grid of true confidence over the workspace box."""

    def __init__(self, curve: SensorCurve, workspace: Workspace, w_th: float) -> None:
        self.curve = curve
        self.workspace = workspace
        self.w_th = w_th
        self.confidence: npt.NDArray[np.float32] = np.full(workspace.shape, 0.5, dtype=np.float32)
        self._reach = curve.max_range_m + 1.0
        self._curve_y = np.ascontiguousarray(curve.y_m, dtype=np.float64)
        self._curve_c = np.ascontiguousarray(curve.confidence, dtype=np.float64)

    def record_segment(self, east0: float, north0: float, yaw0: float, east1: float, north1: float, yaw1: float) -> None:
        """The sonar recorded between two true poses."""
        truth_segment(
            float(east0), float(north0), float(yaw0), float(east1), float(north1), float(yaw1), self._reach,
            self.workspace.cell_m, self.workspace.ix0, self.workspace.iy0, self._curve_y, self._curve_c,
            self.confidence,
        )

    def covered_grid(self) -> npt.NDArray[np.bool_]:
        return self.confidence >= np.float32(self.w_th) - np.float32(1e-6)

    def fraction_covered(self) -> float:
        m = self.workspace.mask
        return float(self.covered_grid()[m].mean())

    def mean_confidence(self) -> float:
        m = self.workspace.mask
        return float(self.confidence[m].astype(np.float64).mean())


def _load_kernel() -> None:
    """Run the kernel once on a small grid, so that a process loads its compiled code (about a second) when
    it imports this module, not at its first segment: a simulator that stalls a second at the start of the
    mission steps the vehicles on without their agents' setpoints."""
    from vehicle_agent.sensor_curve import SensorCurve

    curve = SensorCurve(y_m=np.array([0.0, 2.0, 6.0]), confidence=np.array([0.9, 0.99, 0.5]), name="load")
    ws = Workspace.from_polygon(((0.0, 0.0), (16.0, 0.0), (16.0, 16.0), (0.0, 16.0)), 1.0)
    TruthCoverage(curve, ws, 0.95).record_segment(8.0, 6.0, 1.5, 8.0, 7.0, 1.5)


_load_kernel()
