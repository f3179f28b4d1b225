"""The msgpack codec of the fleet's messages (:mod:`fleet.wire.messages`).

On the wire::

    {"v": 1, "t": "<class name>", "d": {"<field>": <value>, ...}}

packed by msgpack, the fields encoded by :mod:`fleet.wire.schema`. A bad message raises
:class:`MessageDecodeError` (a :class:`~fleet.errors.RejectedInput`) with a ``reason`` slug;
:class:`MessageDecoder` counts them at a process's boundary and carries on (house style 8).
"""


from __future__ import annotations

from typing import Any, Final, TypeVar, overload

import msgpack

from fleet.errors import FleetError, RejectedInput
from fleet.rejections import RejectionCounter
from fleet.wire.messages import Message
from fleet.wire.schema import _BY_NAME, _CLASS_CODECS, _Bad, _type_name

__all__ = [
    "CODEC_VERSION",
    "MAX_MESSAGE_BYTES",
    "MessageDecodeError",
    "MessageDecoder",
    "MessageEncodeError",
    "decode",
    "encode",
]

CODEC_VERSION: Final = 1
MAX_MESSAGE_BYTES: Final = 64 * 1024 * 1024
M = TypeVar("M")


class MessageDecodeError(RejectedInput):
    """Bytes that are not a valid message.

    Attributes:
        reason: ``not_bytes``, ``too_large``, ``malformed`` (not msgpack), ``envelope``, ``version``,
            ``unknown_type``, ``unexpected_type``, ``fields`` (missing or unknown), ``type`` (a value
            of the wrong type), ``non_finite`` or ``array``.
        path: Dotted path of the offending field, empty at the root.
    """

    def __init__(self, message: str, reason: str, path: str = "") -> None:
        super().__init__(f"{path}: {message}" if path else message)
        self.reason = reason
        self.path = path


class MessageEncodeError(FleetError):
    """A message cannot be encoded: a field of the wrong type, a NaN, an unsupported array."""






def encode(message: Message) -> bytes:
    """Encode a message for Zenoh.

    Raises:
        MessageEncodeError: Not a message type, a field of the wrong type, a non-finite number or an
            unsupported array (the message names the field).
    """
    cls = type(message)
    if cls not in _CLASS_CODECS or cls.__name__ not in _BY_NAME:
        raise MessageEncodeError(f"{cls.__name__} is not a telemetry message type")
    try:
        body = _CLASS_CODECS[cls][0](message, "")
    except _Bad as exc:
        raise MessageEncodeError(f"{cls.__name__}.{exc}") from None
    packed: bytes = msgpack.packb({"v": CODEC_VERSION, "t": cls.__name__, "d": body}, use_bin_type=True)
    return packed


@overload
def decode(data: bytes | bytearray | memoryview, expected: type[M]) -> M: ...
@overload
def decode(data: bytes | bytearray | memoryview, expected: None = None) -> Message: ...
def decode(data: bytes | bytearray | memoryview, expected: type[Any] | None = None) -> Any:
    """Decode and validate a message, of type ``expected`` when given.

    Raises:
        MessageDecodeError: Anything wrong with ``data`` (see its ``reason``).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageDecodeError(f"expected bytes, got {_type_name(data)}", "not_bytes")
    raw = bytes(data)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise MessageDecodeError(f"{len(raw)} B is over the {MAX_MESSAGE_BYTES} B limit", "too_large")
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise MessageDecodeError(f"not msgpack: {type(exc).__name__}: {exc}", "malformed") from exc
    if not isinstance(obj, dict) or set(obj) != {"v", "t", "d"}:
        raise MessageDecodeError("not a message envelope {v, t, d}", "envelope")
    if obj["v"] != CODEC_VERSION or isinstance(obj["v"], bool):
        raise MessageDecodeError(f"codec version {obj['v']!r}, this codec reads {CODEC_VERSION}", "version")
    name = obj["t"]
    cls = _BY_NAME.get(name) if isinstance(name, str) else None
    if cls is None:
        raise MessageDecodeError(f"unknown message type {name!r}", "unknown_type")
    if expected is not None and cls is not expected:
        raise MessageDecodeError(f"expected {expected.__name__}, got {name}", "unexpected_type")
    try:
        return _CLASS_CODECS[cls][1](obj["d"], "")
    except _Bad as exc:
        raise MessageDecodeError(f"{name}: {exc}", exc.reason) from None
    except (TypeError, ValueError) as exc:  # a field value the dataclass itself refuses
        raise MessageDecodeError(f"{name}: {exc}", "type") from exc


class MessageDecoder:
    """Decodes messages at a process's boundary: a bad one is counted by reason and dropped.

    Not thread-safe: owned by the thread that owns the component (house style 10). In strict mode (the
    test suite) a rejection raises the :class:`MessageDecodeError` instead.

    Args:
        component: Name in the rejection log.
        rejections: Counter to record into; by default a new one.
        strict: Passed to a new counter (None: from ``FLEET_STRICT``).
    """

    def __init__(
        self,
        component: str = "telemetry_codec",
        *,
        rejections: RejectionCounter | None = None,
        strict: bool | None = None,
    ) -> None:
        self.rejections = rejections if rejections is not None else RejectionCounter(component, strict=strict)
        self.accepted = 0

    @overload
    def decode(self, data: bytes | bytearray | memoryview, expected: type[M]) -> M | None: ...
    @overload
    def decode(self, data: bytes | bytearray | memoryview, expected: None = None) -> Message | None: ...
    def decode(self, data: bytes | bytearray | memoryview, expected: type[Any] | None = None) -> Any:
        """The message (of type ``expected`` when given), or None (counted) when ``data`` is not valid.

        An ``acoustic/rx`` key carries two types: decode with ``expected=None`` and dispatch on the type.
        """
        try:
            message = decode(data, expected)
        except MessageDecodeError as exc:
            self.rejections.reject(exc.reason, str(exc), error=exc)
            return None
        self.accepted += 1
        return message
