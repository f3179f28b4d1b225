"""The project's one exception tree.

Foreign errors (tomllib, gtsam, msgpack, zenoh, pymavlink) are translated at the boundary with
``raise ... from exc`` so that callers only ever catch these::

    FleetError
    ├── ConfigError              a config file or override is invalid (message names key, value, expectation)
    │   └── CredentialError      a certificate or key is missing, expired or not the identity's (fleet.credentials)
    ├── InputError               a log, CSV or other input file cannot be used at all
    ├── RejectedInput            one reading or packet was rejected at a boundary (counted, not fatal)
    │   ├── NonFiniteReading     a sensor reading held NaN or infinity
    │   ├── DecodeError          an acoustic packet failed to decode (fleet.wire.bitpack)
    │   └── MessageDecodeError a msgpack message failed to decode (fleet.wire.messages)
    ├── EncodeError              a value is outside a packet field's declared bounds (fleet.wire.bitpack)
    ├── MessageEncodeError     a message cannot be encoded (fleet.wire.messages)
    ├── EstimatorError           the smoother could not produce an estimate
    ├── TransportError           a Zenoh session or publication failed (fleet.transport.port)
    └── RouterError              the channel emulator's owner thread failed (channel_emulator.runtime.router)

The subclasses defined elsewhere live beside the code that raises them.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "EstimatorError",
    "FleetError",
    "InputError",
    "NonFiniteReading",
    "RejectedInput",
]


class FleetError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(FleetError):
    """A configuration value is missing, unknown or out of range."""


class InputError(FleetError):
    """An input file (alog, CSV, sensor curve) cannot be used."""


class RejectedInput(FleetError):
    """A single reading or packet was rejected at a boundary."""


class NonFiniteReading(RejectedInput):
    """A sensor reading contained NaN or infinity."""


class EstimatorError(FleetError):
    """The trajectory estimator failed."""
