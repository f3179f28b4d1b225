"""The dashboard's viser adapter: draws a :class:`~shoreside.state.FleetState` in the browser."""
