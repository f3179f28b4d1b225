"""The vehicle agent as a process of the distributed runtime.

``agent_process`` (``fleet agent``: the core, a driver and a Zenoh session, one owner thread) and
``telemetry`` (the shoreside telemetry built from the core).
"""
