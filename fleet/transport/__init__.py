"""The publish/subscribe port of every process, and its two implementations.

``port`` (the :class:`~fleet.transport.port.Transport` protocol and key-expression helpers), ``memory``
(an in-process bus, deterministic, no sockets), ``zenoh_transport`` (one ``zenoh.Session``) and
``zenoh_config`` (the topology that sends every inter-vehicle byte through the emulator). Zenoh is loaded
only when a Zenoh session starts or its config is built.
"""
