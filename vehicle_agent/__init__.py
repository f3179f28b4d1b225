"""The vehicle agent's pure core and its adapters.

Core (no I/O): ``sensor_curve`` (lateral range curve), ``reading_model`` (Lemma 1), ``swath`` (cells a reading
sees), ``coverage_map`` (probabilistic map), ``truth_coverage``, ``smoother`` (GTSAM, adaptive window),
``coverage_estimator`` (Algorithm 2), ``odometry``, ``planner`` and ``guidance``. Modules are imported
explicitly (``from vehicle_agent.coverage_map import CoverageMap``) so that importing one does not load GTSAM.
"""
