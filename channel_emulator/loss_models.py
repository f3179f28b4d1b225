"""Stochastic packet-loss models of one directed acoustic link.

Four models, each a frozen keyword-only dataclass with a ``problems()`` validator:

* :class:`BernoulliLoss`: each packet lost independently with probability ``p`` (reason ``bernoulli``).
* :class:`GilbertElliottLoss`: a two-state Markov chain (good / bad) stepped once per packet, with a loss
  probability per state (reason ``gilbert``); :func:`gilbert_from` builds one from a mean loss and a
  mean burst length.
* :class:`RangeLoss`: loss probability rising logistically with range (reason ``range_loss``).
* :class:`FieldLoss`: the field trial's taxonomy: sync loss (nothing detected: no payload, no range),
  complete loss (detected, so a range, but no payload) and per-frame loss (some frames of the packet
  lost). Its defaults lose ~19 % of single-frame packets, close to the ~20 % seen in the field.

:func:`draw_loss` samples one packet's outcome; the Gilbert–Elliott state lives in a
:class:`LinkLossState` owned by the channel model, one per directed link.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = [
    "NO_LOSS",
    "BernoulliLoss",
    "FieldLoss",
    "GilbertElliottLoss",
    "LinkLossState",
    "LossKind",
    "LossModel",
    "LossOutcome",
    "RangeLoss",
    "draw_loss",
    "gilbert_from",
    "loss_from",
]

LossKind = Literal["none", "bernoulli", "gilbert", "range", "field"]
LossOutcome = Literal["ok", "bernoulli", "gilbert", "range_loss", "sync_loss", "complete_loss", "frame_loss"]


def _probability(name: str, v: float) -> Iterator[tuple[str, Any, str]]:
    if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
        yield name, v, "a probability in [0, 1]"


@dataclass(frozen=True, kw_only=True, slots=True)
class BernoulliLoss:
    """Independent loss of each packet with probability ``p``."""

    p: float = 0.2

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        yield from _probability("p", self.p)

    @property
    def mean_loss(self) -> float:
        return self.p


@dataclass(frozen=True, kw_only=True, slots=True)
class GilbertElliottLoss:
    """Bursty loss: a good/bad Markov chain stepped once per packet, then a loss draw in the new state.

    Attributes:
        p_good_to_bad: Per-packet probability of moving from good to bad.
        p_bad_to_good: Per-packet probability of moving from bad to good.
        loss_good: Loss probability in the good state.
        loss_bad: Loss probability in the bad state.
    """

    p_good_to_bad: float = 0.0625
    p_bad_to_good: float = 0.25
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        for name in ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"):
            yield from _probability(name, getattr(self, name))

    @property
    def stationary_bad(self) -> float:
        """Long-run fraction of packets sent in the bad state (0 when the chain never leaves good)."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return 0.0 if total == 0.0 else self.p_good_to_bad / total

    @property
    def mean_loss(self) -> float:
        pb = self.stationary_bad
        return pb * self.loss_bad + (1.0 - pb) * self.loss_good

    @property
    def mean_burst_packets(self) -> float:
        """Mean length of a run of bad-state packets (= of a loss burst when loss_good 0, loss_bad 1)."""
        return math.inf if self.p_bad_to_good == 0.0 else 1.0 / self.p_bad_to_good


@dataclass(frozen=True, kw_only=True, slots=True)
class RangeLoss:
    """Loss probability ``max_loss / (1 + exp(-(r - range_50_m) / range_scale_m))`` at range r in m."""

    range_50_m: float = 3000.0
    range_scale_m: float = 300.0
    max_loss: float = 1.0

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        if not self.range_50_m >= 0:
            yield "range_50_m", self.range_50_m, "a range >= 0"
        if not self.range_scale_m > 0:
            yield "range_scale_m", self.range_scale_m, "a range scale > 0"
        yield from _probability("max_loss", self.max_loss)

    def probability(self, range_m: float) -> float:
        """Loss probability at a 3-D range in m; non-decreasing in range."""
        z = (range_m - self.range_50_m) / self.range_scale_m
        if z < -700.0:  # exp overflow; the logistic is 0 to double precision here
            return 0.0
        return self.max_loss / (1.0 + math.exp(-z))


@dataclass(frozen=True, kw_only=True, slots=True)
class FieldLoss:
    """The field trial's loss taxonomy, drawn in order per packet.

    1. ``sync_loss``: the packet is not detected at all (no payload, no range).
    2. ``complete_loss``: detected, so the arrival gives a range, but no payload decodes.
    3. ``frame_loss``: each frame lost independently; some lost gives a partial packet with a mask, all
       lost is a complete loss.
    """

    sync_loss: float = 0.10
    complete_loss: float = 0.05
    frame_loss: float = 0.05

    def problems(self) -> Iterator[tuple[str, Any, str]]:
        for name in ("sync_loss", "complete_loss", "frame_loss"):
            yield from _probability(name, getattr(self, name))

    def payload_loss(self, n_frames: int = 1) -> float:
        """Probability that the payload is not received whole, for a packet of ``n_frames`` frames."""
        ok = (1.0 - self.sync_loss) * (1.0 - self.complete_loss) * (1.0 - self.frame_loss) ** n_frames
        return 1.0 - ok

    @property
    def mean_loss(self) -> float:
        """Payload loss of a single-frame packet."""
        return self.payload_loss(1)


LossModel = BernoulliLoss | GilbertElliottLoss | RangeLoss | FieldLoss
NO_LOSS = BernoulliLoss(p=0.0)


def gilbert_from(mean_loss: float, mean_burst_packets: float) -> GilbertElliottLoss:
    """A Gilbert–Elliott model (lossless good state, lossy bad state) with the given mean loss and burst.

    Args:
        mean_loss: Long-run fraction of packets lost, in [0, 1].
        mean_burst_packets: Mean number of consecutive losses, >= 1.

    Raises:
        ValueError: The pair is not reachable (it needs ``mean_loss <= burst / (1 + burst)``).
    """
    if not 0.0 <= mean_loss <= 1.0:
        raise ValueError(f"mean_loss must be a probability in [0, 1], got {mean_loss!r}")
    if not mean_burst_packets >= 1.0:
        raise ValueError(f"mean_burst_packets must be >= 1, got {mean_burst_packets!r}")
    if mean_loss == 1.0:
        return GilbertElliottLoss(p_good_to_bad=1.0, p_bad_to_good=0.0)
    p_bg = 1.0 / mean_burst_packets
    p_gb = mean_loss * p_bg / (1.0 - mean_loss)
    if p_gb > 1.0:
        raise ValueError(
            f"mean loss {mean_loss} with bursts of {mean_burst_packets} packets is not reachable "
            f"(at most {mean_burst_packets / (1 + mean_burst_packets):.3f})"
        )
    return GilbertElliottLoss(p_good_to_bad=p_gb, p_bad_to_good=p_bg)


def loss_from(kind: LossKind, loss_probability: float = 0.2, *, burst_packets: float = 4.0) -> LossModel:
    """A loss model from an operator's ``--loss P --model KIND``.

    ``field`` splits the loss between sync, complete and frame loss (shares 1/2, 1/4, 1/4 of
    ``-log(1 - P)``), so that a single-frame packet's payload is lost with probability exactly ``P``
    (``P = 1`` loses everything to sync loss); ``gilbert`` uses bursts of ``burst_packets`` when
    reachable, else the longest burst that reaches ``P``.

    Raises:
        ValueError: Unknown kind, a probability outside [0, 1], or ``range`` (not set by a probability).
    """
    if not 0.0 <= loss_probability <= 1.0:
        raise ValueError(f"loss probability must be in [0, 1], got {loss_probability!r}")
    p = float(loss_probability)
    if kind == "none":
        return NO_LOSS
    if kind == "bernoulli":
        return BernoulliLoss(p=p)
    if kind == "gilbert":
        if p < 1.0:
            burst_packets = max(burst_packets, p / (1.0 - p))
        return gilbert_from(p, max(1.0, burst_packets))
    if kind == "field":
        q = 1.0 - p
        return FieldLoss(sync_loss=1.0 - q**0.5, complete_loss=1.0 - q**0.25, frame_loss=1.0 - q**0.25)
    if kind == "range":
        raise ValueError("the range loss model is set by range_50_m and range_scale_m, not a probability")
    raise ValueError(f"loss model must be one of none, bernoulli, gilbert, range, field; got {kind!r}")


class LinkLossState:
    """Per-directed-link state of the loss process (the Gilbert–Elliott chain's state).

    The state resets to good whenever the link's effective loss model changes (a fault applied or
    cleared).
    """

    __slots__ = ("bad", "model")

    def __init__(self, model: LossModel) -> None:
        self.model = model
        self.bad = False

    def use(self, model: LossModel) -> None:
        """Switch to ``model``; resets the chain to good if it differs from the current one."""
        if model is not self.model and model != self.model:
            self.model = model
            self.bad = False


def draw_loss(
    state: LinkLossState, *, range_m: float, n_frames: int, rng: np.random.Generator
) -> tuple[LossOutcome, tuple[bool, ...] | None]:
    """Sample one packet's fate under the link's current model.

    Args:
        state: The link's loss state (its model; advanced in place for Gilbert–Elliott).
        range_m: True 3-D range of the link at send time, m (for :class:`RangeLoss`).
        n_frames: Frames in the packet (for :class:`FieldLoss`).
        rng: Source of all randomness.

    Returns:
        The outcome and, for ``frame_loss``, the received-frame mask (a non-empty strict subset).
    """
    m = state.model
    if isinstance(m, BernoulliLoss):
        return ("bernoulli" if rng.random() < m.p else "ok"), None
    if isinstance(m, GilbertElliottLoss):
        u_step, u_loss = rng.random(2)
        state.bad = (u_step >= m.p_bad_to_good) if state.bad else (u_step < m.p_good_to_bad)
        lost = u_loss < (m.loss_bad if state.bad else m.loss_good)
        return ("gilbert" if lost else "ok"), None
    if isinstance(m, RangeLoss):
        return ("range_loss" if rng.random() < m.probability(range_m) else "ok"), None
    u_sync, u_complete = rng.random(2)
    if u_sync < m.sync_loss:
        return "sync_loss", None
    if u_complete < m.complete_loss:
        return "complete_loss", None
    if m.frame_loss <= 0.0:
        return "ok", None
    kept = rng.random(n_frames) >= m.frame_loss
    n_kept = int(kept.sum())
    if n_kept == n_frames:
        return "ok", None
    if n_kept == 0:
        return "complete_loss", None
    return "frame_loss", tuple(bool(k) for k in kept)
