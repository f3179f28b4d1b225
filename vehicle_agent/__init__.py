"""vehicle_agent."""
