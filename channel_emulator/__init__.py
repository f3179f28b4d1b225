"""The acoustic channel: a pure model (modem rates, time of flight, TDMA, collisions, losses, faults) that
both the emulator's Zenoh router and the in-process runner use."""

from channel_emulator.channel_model import (
    ChannelCounters,
    ChannelModel,
    ChannelParams,
    FaultSettings,
    LinkCounters,
    RxEvent,
    TxEvent,
    measured_range_m,
)
from channel_emulator.loss_models import (
    BernoulliLoss,
    FieldLoss,
    GilbertElliottLoss,
    RangeLoss,
    gilbert_from,
    loss_from,
)

__all__ = [
    "BernoulliLoss",
    "ChannelCounters",
    "ChannelModel",
    "ChannelParams",
    "FaultSettings",
    "FieldLoss",
    "GilbertElliottLoss",
    "LinkCounters",
    "RangeLoss",
    "RxEvent",
    "TxEvent",
    "gilbert_from",
    "loss_from",
    "measured_range_m",
]
