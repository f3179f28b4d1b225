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
from channel_emulator.modem import MODEM_RATES, airtime_s, project_range_2d

__all__ = [
    "MODEM_RATES",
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
    "airtime_s",
    "gilbert_from",
    "loss_from",
    "measured_range_m",
    "project_range_2d",
]
