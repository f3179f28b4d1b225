"""Garbage for flood tests: random payloads and mutated copies of a valid one, bounded in number and size."""

from __future__ import annotations

from typing import Final

import numpy as np

FLOOD: Final = 10_000
"""Payloads per key in every flood test."""


def garbage(base: bytes, rng: np.random.Generator, n: int = FLOOD, max_bytes: int = 512) -> list[bytes]:
    """``n`` payloads of at most ``max_bytes``: half random bytes, half ``base`` with one or two bytes
    replaced, inserted or deleted (or cut short there).

    Two edits cannot turn a name of eight letters into a vehicle's four, so a mutated copy of a message
    naming vehicle ``zzzzzzzz`` is never taken for a real vehicle's.
    """
    out = []
    for i in range(n):
        if i % 2 == 0:
            out.append(rng.bytes(int(rng.integers(0, max_bytes + 1))))
            continue
        b = bytearray(base[:max_bytes])
        for _ in range(int(rng.integers(1, 3))):
            at = int(rng.integers(0, max(1, len(b))))
            op = int(rng.integers(0, 4))
            if op == 0 and b:
                b[at] = int(rng.integers(0, 256))
            elif op == 1:
                b.insert(at, int(rng.integers(0, 256)))
            elif op == 2 and b:
                del b[at]
            else:
                b = b[:at]
        out.append(bytes(b))
    return out
