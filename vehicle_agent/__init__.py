"""The vehicle agent: its pure core here, its adapters in ``drivers`` and ``runtime``.

Core (no I/O, no Zenoh, MAVLink, viser or msgpack): ``sensor_curve`` (lateral range curve),
``reading_model`` (Lemma 1), ``swath`` (cells a reading sees), ``coverage_map`` (probabilistic map),
``truth_coverage``, ``smoother`` (GTSAM, adaptive window), ``coverage_estimator`` (Algorithm 2),
``cooperative`` (decentralised estimation from acoustic packets), ``odometry``, ``uncertainty``,
``spacing``, ``planner``, ``lawnmower``, ``adaptive_planner``, ``completion``, ``guidance`` and
``agent_core`` (one vehicle's core). ``beliefs`` holds the plain values they pass, the agent's input
:class:`~vehicle_agent.beliefs.SensorFrame` among them.

Rooms above the core: ``vehicle_agent.drivers`` (the vehicle: simulated over Zenoh, or an autopilot over
MAVLink) and ``vehicle_agent.runtime`` (the agent process). Modules are imported explicitly
(``from vehicle_agent.coverage_map import CoverageMap``) so that importing one does not load GTSAM.
"""
