"""The pymavlink codec set up for MAVLink 2 and ArduPilot's dialect.

The dialect module is imported directly (``pymavlink.dialects.v20.ardupilotmega``, which has
``VISION_POSITION_DELTA``), so messages are MAVLink 2 whatever ``MAVLINK20`` says and nothing here sets an
environment variable. ``mavutil`` is re-exported for its flight-mode tables only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, Final

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fleet.mavlink.links import Chunk

__all__ = [
    "MavlinkCodec",
    "encode_all",
    "mavlink",
    "mavutil",
]

# ---------------------------------------------------------------------------------------------- codec

# What pymavlink's parser can raise on hostile bytes even in robust mode (found by the fuzz tests).
_PARSE_ERRORS: Final = (mavlink.MAVError, struct.error, ValueError, IndexError, KeyError, TypeError,
                        UnicodeDecodeError, OverflowError)


class MavlinkCodec:
    """Encodes outgoing messages with one sequence counter and parses each input stream separately.

    Not thread-safe: :meth:`parse` belongs to the one reading thread; :meth:`encode` to whoever holds the
    owner's send lock.

    Args:
        system_id: our MAVLink system id (1-255).
        component_id: our MAVLink component id (0-255).
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        self._tx = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parsers: dict[int, Any] = {}
        self.system_id = system_id
        self.component_id = component_id

    def encode(self, msg: Any) -> bytes:
        """The wire bytes of ``msg`` (MAVLink 2), advancing our sequence number."""
        buf = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        return buf

    def parse(self, chunk: Chunk) -> list[Any]:
        """Every message completed by ``chunk``, including pymavlink's ``BAD_DATA`` and ``UNKNOWN_*``.

        A parser failure that pymavlink does not turn into ``BAD_DATA`` itself is returned as one, and
        that stream's parser is replaced (its buffered bytes are dropped).
        """
        parser = self._parsers.get(chunk.stream)
        if parser is None:
            if len(self._parsers) > 64:  # streams of long-gone peers
                self._parsers.clear()
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._parsers[chunk.stream] = parser
        try:
            msgs = parser.parse_buffer(chunk.data)
        except _PARSE_ERRORS as exc:
            del self._parsers[chunk.stream]
            return [mavlink.MAVLink_bad_data(bytearray(chunk.data[:64]), f"parser error: {exc!r}")]
        return list(msgs) if msgs else []

    def reset(self) -> None:
        """Forget every stream's partial input."""
        self._parsers.clear()


def encode_all(codec: MavlinkCodec, msgs: Sequence[Any]) -> bytes:
    """The wire bytes of several messages, in order."""
    return b"".join(codec.encode(m) for m in msgs)
