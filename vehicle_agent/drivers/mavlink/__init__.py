"""The MAVLink vehicle driver and its parts.

``driver`` (:class:`~vehicle_agent.drivers.mavlink.driver.MavlinkVehicleDriver`, the agent's driver),
``link`` (the link to the autopilot: reader thread, heartbeat watchdog, bounded queue), ``decode``
(messages -> typed readings, bad input counted), ``clock_sync`` (the autopilot's boot time -> the agent's
clock), ``keyframes`` (readings -> per-keyframe sensor frames) and ``commands`` (position targets, modes,
arming, mission upload).
"""
