"""The models of a training config: built once, with their initial weights read once.

The trainer, the exporter and the tests build their networks here (never through the
training loop): :func:`build_model` (and :func:`build_model_with_report`, which also says
what loading the pretrained weights did), :func:`open_pretrained` and
:func:`with_pretrained_variant` (the paper's released weights select ``variant: paper``).
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

from torch import nn

from mafs_tools.errors import ConfigError, InputError
from training.config import TrainConfig
from training.models.checkpoints import LoadReport, WeightsFile, load_weights, open_weights
from training.models.segformer import PAPER_MIT_B0, SegFormer
from training.models.unet_vgg16 import PaperUNetVGG16, UNetVGG16


def build_model(config: TrainConfig) -> nn.Module:
    """The model of ``config``, with initial weights when ``config.pretrained`` names a file."""
    return build_model_with_report(config)[0]


def build_model_with_report(
    config: TrainConfig, weights: WeightsFile | None = None
) -> tuple[nn.Module, LoadReport | None]:
    """The model of ``config`` and, when ``config.pretrained`` names a file, what loading it
    did (which layout it found, how many tensors it loaded). ``weights``: that file already
    opened (:func:`open_pretrained`; None: opened here)."""
    model: nn.Module
    paper = config.variant == "paper"
    if config.model == "segformer":
        model = SegFormer(config.num_classes, PAPER_MIT_B0 if paper else None)
    elif paper:
        model = PaperUNetVGG16(config.num_classes)
    else:
        model = UNetVGG16(config.num_classes, batch_norm=config.batch_norm)
    if not config.pretrained:
        warnings.warn(
            "no --pretrained weights: the encoder starts from random initialisation", stacklevel=2
        )
        return model, None
    weights = weights or open_pretrained(config)
    if weights.variant != config.variant:
        raise ConfigError(
            f"{weights.path}: {weights.describe()} needs variant {weights.variant}, "
            f"the config says {config.variant}"
        )
    return model, load_weights(model, weights, config.model)


def open_pretrained(config: TrainConfig) -> WeightsFile:
    """The ``config.pretrained`` file, read and recognised (nothing is downloaded)."""
    path = Path(str(config.pretrained))
    if not path.is_file():
        raise InputError(f"{path}: pretrained weights not found (nothing is downloaded)")
    return open_weights(path)


def with_pretrained_variant(config: TrainConfig, weights: WeightsFile | None = None) -> TrainConfig:
    """``config`` with the model variant its ``pretrained`` weights need: the paper's
    released models (bubbliiiing layout) select ``variant: paper``. ``weights``: the
    ``config.pretrained`` file already opened (:func:`open_pretrained`), so that a caller
    that also builds the model reads it once."""
    if not config.pretrained:
        return config
    variant = (weights or open_pretrained(config)).variant
    return config if variant == config.variant else replace(config, variant=variant)
