"""MAVLink plumbing shared by the agent's driver and the simulated autopilot.

``endpoint`` (endpoint strings; no sockets, no pymavlink: the config imports it), ``config`` (the
``[vehicles.NAME.mavlink]`` table), ``links`` (byte links over UDP and TCP) and ``codec`` (pymavlink,
MAVLink 2, ArduPilot's dialect).
"""
