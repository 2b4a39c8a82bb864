"""An exponential moving average (EMA) of a model's weights, updated after every optimiser
step (``ema_decay`` in :class:`~training.config.TrainConfig`).

Update ``n`` (0-based: the ``n + 1``-th optimiser step) sets ``a <- d_n * a + (1 - d_n) * w``
for every floating-point parameter and buffer ``w`` of the model (BatchNorm's running
statistics are averaged too; integer buffers such as ``num_batches_tracked`` are copied),
with the warm-up of timm's ``ModelEmaV2``: ``d_n = min(decay, (1 + n) / (10 + n))``. The
first updates thus follow the model closely and the average forgets its random start; the
configured ``decay`` is reached after ``(10 * decay - 1) / (1 - decay)`` steps (0.99: 890,
0.995: 1790, 0.999: 8990), before which the average spans about the last ``n / 9`` steps.
The average starts as a copy of the model and never writes back to it.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn


def effective_decay(decay: float, updates: int) -> float:
    """The decay of update number ``updates`` (0-based, one per optimiser step):
    ``min(decay, (1 + updates) / (10 + updates))``."""
    return min(decay, (1 + updates) / (10 + updates))


@torch.no_grad()
def update_average_(
    average: dict[str, torch.Tensor], current: dict[str, torch.Tensor], decay: float
) -> None:
    """In place, for every name of ``current``: ``average = decay * average + (1 - decay) *
    current`` for floating-point tensors (same shapes), a copy of ``current`` for the rest."""
    for name, value in current.items():
        target = average[name]
        if target.is_floating_point():
            target.lerp_(value.to(target.dtype), 1.0 - decay)
        else:
            target.copy_(value)


class WeightAverage:
    """The EMA of a training model's weights: a frozen copy of the model in eval mode
    (:attr:`model`: what validation, checkpoints and the export use), blended with the
    training model by :meth:`update` after each optimiser step.

    In a checkpoint (:func:`checkpoint_weights`) the average is ``model``, the key every
    reader of a mafs checkpoint takes (export, ``--pretrained``), and the training model's
    own weights are ``training_model``, which only resume reads."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.decay = decay
        self.updates = 0
        """Optimiser steps averaged so far (the warm-up's ``n``)."""

    def update(self, model: nn.Module) -> None:
        """Blend ``model``'s current weights (parameters and buffers) into the average."""
        decay = effective_decay(self.decay, self.updates)
        update_average_(self.model.state_dict(), model.state_dict(), decay)
        self.updates += 1


def checkpoint_weights(model: nn.Module, average: WeightAverage | None) -> dict[str, Any]:
    """The weights entries of a training checkpoint (tensors and an int, which
    ``torch.load(weights_only=True)`` reads): without an average, ``model``, the weights of
    the training model ``model``; with one, ``model``, the average, ``training_model``, the
    training model's, and ``ema_updates``, the average's update count."""
    if average is None:
        return {"model": model.state_dict()}
    return {
        "model": average.model.state_dict(),
        "training_model": model.state_dict(),
        "ema_updates": average.updates,
    }


def restore_weights(model: nn.Module, average: WeightAverage | None, state: dict[str, Any]) -> None:
    """Load the entries :func:`checkpoint_weights` wrote into ``state`` back: the training
    weights into ``model``, the average and its update count into ``average``."""
    if average is None:
        model.load_state_dict(state["model"])
        return
    model.load_state_dict(state["training_model"])
    average.model.load_state_dict(state["model"])
    average.updates = int(state["ema_updates"])
