"""The agent's vehicle drivers: sensor keyframes in, guidance out.

``port`` (the :class:`~vehicle_agent.drivers.port.VehicleDriver` protocol), ``sim`` (the simulated vehicle
over Zenoh) and ``mavlink`` (an ArduPilot autopilot, or ``fleet mavsim``).
"""
