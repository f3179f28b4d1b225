"""The one split of a mission's seed into independent random streams.

Every process that draws randomness for a mission takes its stream from here, so that the distributed
runtime (simulator and emulator in separate processes) draws exactly what the in-process runner draws:
``SeedSequence(mission.seed).spawn(n + 1)``, child ``i`` for the ``i``-th vehicle of the config (its truth
and sensors), child ``n`` for the acoustic channel.
"""

from __future__ import annotations

import numpy as np

from fleet.config import Config

__all__ = ["channel_rng", "vehicle_rngs"]


def _children(cfg: Config) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(cfg.mission.seed).spawn(len(cfg.vehicles) + 1)


def vehicle_rngs(cfg: Config) -> dict[str, np.random.Generator]:
    """Each vehicle's generator (truth and sensors), by name, in the config's order."""
    return {name: np.random.default_rng(child) for name, child in zip(cfg.vehicles, _children(cfg), strict=False)}


def channel_rng(cfg: Config) -> np.random.Generator:
    """The acoustic channel's generator (losses, ranging noise, collisions)."""
    return np.random.default_rng(_children(cfg)[-1])
