"""The shared ground floor: what every other package stands on, and nothing above it.

``config`` (the mission TOML as frozen dataclasses), ``errors`` (the one exception tree), ``clock``,
``keys`` (every Zenoh key expression), ``geodetic`` (the mission's local frame), ``modem`` (the acoustic
modem's rates, airtime and ranging), ``rejections`` (counting bad input), ``results`` (the ``result.json``
record) and ``process_kit`` (what every process of the distributed runtime shares). Its rooms:
``fleet.wire`` (messages and codecs), ``fleet.transport`` (the publish/subscribe port and its twins) and
``fleet.mavlink`` (MAVLink endpoints, sockets and codec).

Modules are imported explicitly (``from fleet.config import load_config``); the package itself is light.
"""
