"""shoreside: the operator's dashboard in the browser (viser), over the fleet's Zenoh telemetry.

``state`` is the pure model of what the operator sees (with ``scenarios``, ``view`` and ``colormap``),
``feed`` the Zenoh subscriber side, ``ui`` the viser rendering and fault console, and
``dashboard_process`` the ``fleet dashboard`` entry point.
"""

from shoreside.feed import TelemetryFeed
from shoreside.scenarios import Scenario, scenarios
from shoreside.state import FleetState
from shoreside.view import TopView, fit_view, top_view

__all__ = ["FleetState", "Scenario", "TelemetryFeed", "TopView", "fit_view", "scenarios", "top_view"]
