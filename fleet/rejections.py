"""Counting of rejected input at the boundaries of the system.

Bad input never crashes a vehicle (house style 8): a boundary that rejects a reading or a packet calls
:meth:`RejectionCounter.reject`, which counts it by reason and logs the first of each reason once. In
strict mode (the test suite sets it) the same call raises instead, so a test sees every rejection.
"""

from __future__ import annotations

import logging
import os
from collections import Counter

from fleet.errors import RejectedInput

__all__ = ["RejectionCounter", "strict_mode"]

_log = logging.getLogger(__name__)


def strict_mode() -> bool:
    """Whether rejections raise (``FLEET_STRICT=1``) instead of being counted."""
    return os.environ.get("FLEET_STRICT", "") == "1"


class RejectionCounter:
    """Counts rejected inputs by reason; logs each reason once.

    Not thread-safe: owned by the one thread that owns the component it belongs to.
    """

    def __init__(self, component: str, *, strict: bool | None = None) -> None:
        self.component = component
        self.counts: Counter[str] = Counter()
        self._strict = strict_mode() if strict is None else strict

    def reject(self, reason: str, detail: str = "", *, error: RejectedInput | None = None) -> None:
        """Record one rejection; raise it instead when strict."""
        self.counts[reason] += 1
        if self._strict:
            raise error if error is not None else RejectedInput(f"{self.component}: {reason}: {detail}")
        if self.counts[reason] == 1:
            _log.warning("%s rejected input (%s): %s; further ones are only counted", self.component, reason, detail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))
