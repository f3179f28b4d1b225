"""Simulated vehicles and missions: everything the fleet needs when there is no sea.

``vehicle`` (truth and simulated sensors of one vehicle), ``autopilot`` (an ArduSub-like autopilot for
``fleet mavsim``), ``sim_process`` (``fleet sim``: the simulated vehicles over Zenoh), ``mavsim_process``
(``fleet mavsim``: a simulated vehicle that speaks MAVLink), ``mavsim_truth``, ``runner`` (the
deterministic in-process mission runner), ``experiments`` (planner comparisons over seeds) and
``synthetic_fleet`` (a fleet over real Zenoh with no agents, for the dashboard's tests and demo).
"""
