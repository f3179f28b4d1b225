"""The channel model's parameters from a mission config's ``[channel]`` table (one place for both the
emulator process and the in-process runner)."""

from __future__ import annotations

from channel_emulator.channel_model import ChannelParams
from channel_emulator.loss_models import loss_from
from fleet.config import Config

__all__ = ["channel_params"]


def channel_params(cfg: Config) -> ChannelParams:
    """TDMA slots in the order of ``[vehicles]``, the configured rate, horizon and default loss model."""
    ch = cfg.channel
    return ChannelParams(
        sound_speed_mps=ch.sound_speed_mps,
        range_sigma_m=ch.range_sigma_m,
        default_rate=ch.rate,
        overhead_s=ch.overhead_s,
        tdma_slot_s=ch.tdma_slot_s,
        tdma_order=tuple(cfg.vehicles),
        tdma_epoch_s=0.0,
        guard_s=ch.guard_s,
        max_range_m=ch.max_range_m,
        loss=loss_from(ch.loss_model, ch.loss_probability, burst_packets=ch.burst_packets),
    )
