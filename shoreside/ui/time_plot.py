"""A live uPlot of one per-vehicle history (covered fraction, covariance trace) against mission time."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from shoreside.state import FleetState
from shoreside.ui.drawing import VehicleColours, css_rgb

__all__ = ["TimePlot"]


class TimePlot:
    """One uPlot in the panel, one series per vehicle, resampled on 200 points from 0 to now.

    Args:
        gui: The viser GUI (the plot goes where the caller's folder is).
        state: The state model (read by :meth:`draw` on the render thread).
        colours: The vehicles' colours.
        attr: The :class:`~shoreside.state.VehicleState` history plotted (``coverage``, ``cov_trace``).
        hold_first: Before a vehicle's first point, plot that point's value (else zero).
        title, scales: As ``gui.add_uplot``'s.
    """

    def __init__(
        self,
        gui: Any,
        state: FleetState,
        colours: VehicleColours,
        *,
        attr: str,
        hold_first: bool,
        title: str,
        scales: dict[str, Any],
    ) -> None:
        self.state, self.colours, self.attr, self.hold_first = state, colours, attr, hold_first
        names = list(state.vehicles)
        self.handle = gui.add_uplot(
            (np.zeros(2), *[np.zeros(2) for _ in names]), self._series(names), title=title, aspect=2.0, scales=scales
        )

    def _series(self, names: Sequence[str]) -> tuple[dict[str, Any], ...]:
        return ({"label": "mission time (s)"}, *[
            {"label": n, "stroke": css_rgb(self.colours.of(n)), "width": 2} for n in names
        ])

    def draw(self, now_s: float) -> None:
        """Resample every vehicle's history up to mission time ``now_s`` and send it."""
        names = list(self.state.vehicles)
        grid = np.linspace(0.0, max(now_s, 1.0), 200)
        series = []
        for n in names:
            h = getattr(self.state.vehicles[n], self.attr)
            if len(h):
                series.append(np.interp(grid, h.t_s, h.values, left=h.values[0] if self.hold_first else 0.0))
            else:
                series.append(np.zeros_like(grid))
        if len(series) + 1 != len(self.handle.data):  # a vehicle joined: its series needs a label
            self.handle.series = self._series(names)
        self.handle.data = (grid, *series)
