"""What every benchmark records about the machine it ran on."""

from __future__ import annotations

import importlib.metadata
import os
import platform
from typing import Any

__all__ = ["machine_info"]


def machine_info() -> dict[str, Any]:
    """Python, platform, processor, core count and the versions of the libraries measured."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
    for dist in ("numpy", "scipy", "gtsam", "eclipse-zenoh"):
        try:
            info[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    return info
