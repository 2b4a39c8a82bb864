"""Input conversion for weights trained on another normalisation."""

from __future__ import annotations

import torch
from torch import nn

from mafs_tools.modelcard import IMAGENET_MEAN, IMAGENET_STD


class UnitRangeInput(nn.Module):
    """(N, 3, H, W) ImageNet-normalised RGB -> the same image scaled to [0, 1] (``x / 255``).

    The paper's models (bubbliiiing code) were trained on ``x / 255`` only; with this first
    layer they take the same input as every mafs model, so training data, export sidecars
    and ``mafs localize --model`` need no special case. No parameters: the state dict is
    unchanged.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean
