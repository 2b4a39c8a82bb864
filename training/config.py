"""Training configuration: typed dataclasses, loaded from YAML, overridable with ``--set``
(the grammar of :mod:`mafs_tools.config`)."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, is_dataclass
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import yaml

from mafs_tools.config import Configured, Setting, build, dataclass_fields, flatten, read_yaml
from mafs_tools.errors import ConfigError

if TYPE_CHECKING:
    if sys.version_info >= (3, 11):
        from importlib.resources.abc import Traversable
    else:  # Python 3.10
        from importlib.abc import Traversable

ModelName = Literal["segformer", "unet"]
"""SegFormer-B0 (UAV frames) or the VGG16 U-Net (satellite maps)."""
MODEL_NAMES: tuple[ModelName, ...] = get_args(ModelName)
Sampling = Literal["frame", "tile"]
"""How a model meets its images, in training as at inference: ``frame``, the whole image
resized to ``input_size`` x ``input_size`` (``mafs segment`` and ``localize --model`` feed
UAV frames so); ``tile``, ``input_size`` crops at the image's own resolution (``mafs
segment`` tiles a map so)."""
SAMPLINGS: tuple[Sampling, ...] = get_args(Sampling)
LOSS_PARTS = ("ce", "focal", "dice", "lovasz")
"""The terms a ``loss`` sums, joined by ``+``."""
RecipeName = Literal["paper", "cpu"]
"""The installed schedules (``training/configs/``): ``paper``, the paper's settings (512 px,
ImageNet weights, 250 epochs on a GPU); ``cpu``, SegFormer-B0 from random weights in a few
minutes on 2 CPU cores (``segformer_b0_cpu.yaml``, measured in ``docs/benchmarks.md``)."""
RECIPE_NAMES: tuple[RecipeName, ...] = get_args(RecipeName)
RECIPE_FILES: dict[tuple[ModelName, RecipeName], str] = {
    ("segformer", "paper"): "segformer_b0_uav.yaml",
    ("unet", "paper"): "unet_vgg16_sat.yaml",
    ("segformer", "cpu"): "segformer_b0_cpu.yaml",
}


@dataclass
class StageConfig:
    """One stage of the schedule: epochs, batch size, whether the encoder is frozen."""

    name: str = "train"
    epochs: int = 1
    batch_size: int = 8
    freeze_encoder: bool = False


@dataclass
class TrainConfig:
    model: ModelName = "segformer"
    """``segformer`` (SegFormer-B0) or ``unet`` (VGG16 U-Net)."""
    num_classes: int = 7
    input_size: int = 512
    sampling: Sampling = "frame"
    """``frame`` (UAV frames: the whole image resized to the input) or ``tile`` (maps:
    crops at the image's own resolution); augmentation scales around that view."""
    scale_min: float = 0.5
    """Smallest random scale of the training augmentation, relative to the model's view
    (the paper: 0.5)."""
    scale_max: float = 2.0
    """Largest random scale of the training augmentation (the paper: 2.0)."""
    rotate_deg: float = 180.0
    """Random rotation of the training augmentation, +- degrees (nadir frames: any)."""
    batch_norm: bool = False
    """U-Net only: the vgg16_bn encoder."""
    stages: list[StageConfig] = field(default_factory=lambda: [StageConfig()])
    lr: float = 1e-4
    weight_decay: float = 1e-2
    warmup_epochs: float = 0.0
    loss: str = "ce+dice"
    """Distinct terms of :data:`LOSS_PARTS` joined by ``+``, summed: ``ce`` and ``focal``
    per pixel, ``dice`` and ``lovasz`` per class (the IoU's surrogates); e.g. ``ce+dice``."""
    class_weights: bool = True
    val_every: int = 1
    seed: int = 0
    workers: int = 0
    amp: bool = True
    """Mixed precision on CUDA (ignored on CPU)."""
    max_device_batch: int = 0
    """Largest batch that fits on the device; larger stage batches accumulate gradients
    (0: no limit)."""
    sync_bn: bool = False
    ema_decay: float = 0.0
    """Decay of the exponential moving average of the weights, per optimiser step, with a
    warm-up (:mod:`training.ema`); validation, ``best.pt``/``last.pt`` and the export then
    use the average. 0: no average (the training model itself), in [0, 1)."""
    pretrained: str | None = None
    """Path of initial weights (``mafs train --pretrained``): ImageNet weights (torchvision
    VGG16 or Hugging Face mit-b0), a mafs checkpoint, or the paper's released model
    (bubbliiiing layout, which selects ``variant: paper``); nothing is downloaded."""
    variant: str = "mafs"
    """``mafs`` or ``paper``: the architecture of the paper's released models (SegFormer-B0
    numerics / U-Net decoder of the bubbliiiing code), set when their weights are loaded."""
    schema: str = "mafs-uav"

    def __post_init__(self) -> None:
        if not isinstance(self.stages, list) or not all(
            isinstance(s, (StageConfig, dict)) for s in self.stages
        ):
            raise ConfigError(f"stages must be a list of stage mappings, got {self.stages!r}")
        try:
            self.stages = [
                s if isinstance(s, StageConfig) else StageConfig(**s) for s in self.stages
            ]
        except TypeError as exc:
            raise ConfigError(f"stages: {exc}") from None
        for stage in self.stages:
            _check_types(stage, "stages.")
        _check_types(self)
        if self.model not in ("segformer", "unet"):
            raise ConfigError(f"model must be segformer or unet, got {self.model!r}")
        if self.sampling not in SAMPLINGS:
            raise ConfigError(f"sampling must be frame or tile, got {self.sampling!r}")
        if self.variant not in ("mafs", "paper"):
            raise ConfigError(f"variant must be mafs or paper, got {self.variant!r}")
        if self.variant == "paper" and self.model == "unet" and self.batch_norm:
            raise ConfigError("the paper's U-Net has no BatchNorm: set batch_norm false")
        if not self.stages or any(s.epochs < 0 or s.batch_size < 1 for s in self.stages):
            raise ConfigError("each stage needs epochs >= 0 and batch_size >= 1")
        if self.input_size < 32 or self.input_size % 32:
            raise ConfigError(
                f"input_size must be a positive multiple of 32, got {self.input_size}"
            )
        if not 1 <= self.num_classes <= 255:
            raise ConfigError(f"num_classes must be in 1..255, got {self.num_classes}")
        if not 0 < self.scale_min <= self.scale_max <= 8:
            raise ConfigError(
                f"scale_min and scale_max must satisfy 0 < scale_min <= scale_max <= 8, got "
                f"{self.scale_min} and {self.scale_max}"
            )
        if not 0 <= self.rotate_deg <= 180:
            raise ConfigError(f"rotate_deg must be in 0..180, got {self.rotate_deg}")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        parts = self.loss.split("+")
        if any(p not in LOSS_PARTS for p in parts) or len(set(parts)) != len(parts):
            raise ConfigError(
                f"loss must join distinct terms of {', '.join(LOSS_PARTS)} with '+' "
                f"(e.g. ce+dice), got {self.loss!r}"
            )
        for name in ("lr", "val_every"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("weight_decay", "warmup_epochs", "workers", "max_device_batch", "seed"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def total_epochs(self) -> int:
        return sum(s.epochs for s in self.stages)

    def stage_at(self, epoch: int) -> StageConfig:
        end = 0
        for stage in self.stages:
            end += stage.epochs
            if epoch < end:
                return stage
        return self.stages[-1]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_SCALARS: dict[str, tuple[type, ...]] = {
    "int": (int,),
    "float": (int, float),
    "bool": (bool,),
    "str": (str,),
    "str | None": (str, type(None)),
}


def _check_types(config: object, prefix: str = "") -> None:
    """Every scalar field of a config dataclass has its declared type (bool is not an int)."""
    for f in dataclass_fields(config):
        allowed = _SCALARS.get(str(f.type))
        if allowed is None:
            continue
        value = getattr(config, f.name)
        if (isinstance(value, bool) and bool not in allowed) or not isinstance(value, allowed):
            raise ConfigError(f"{prefix}{f.name} must be of type {f.type}, got {value!r}")
        if str(f.type) == "float" and isinstance(value, int | float):
            setattr(config, f.name, float(value))


def default_config_file(model: str | None, recipe: str = "paper") -> Traversable:
    """The settings of ``recipe`` for ``model`` (``training/configs/*.yaml``, installed with
    it; default: the paper's)."""
    name = RECIPE_FILES.get((model if model == "unet" else "segformer", recipe))  # type: ignore[arg-type]
    if name is None:
        have = ", ".join(r for m, r in RECIPE_FILES if m == (model or "segformer"))
        raise ConfigError(f"no {recipe!r} recipe for {model}: the recipes of {model} are {have}")
    return files("training").joinpath("configs").joinpath(name)  # one name a call: 3.10


def configure(
    path: str | Path | None,
    overrides: Sequence[str] = (),
    model: str | None = None,
    options: Sequence[Setting] = (),
    recipe: str = "paper",
) -> Configured[TrainConfig]:
    """A config in the order of :func:`~mafs_tools.config.build`: YAML (default: the
    model's ``recipe``, the paper's settings unless named) < ``model`` (the MODEL argument)
    and the CLI ``options`` (e.g. ``--pretrained``) < the ``KEY=VALUE`` overrides
    (``--set``), with the source of every value."""
    source: Path | Traversable = (
        Path(path) if path is not None else default_config_file(model, recipe)
    )
    given = [Setting("model", model, "MODEL argument")] if model is not None else []
    return build(TrainConfig, read_yaml(source), [*given, *options], overrides)


def completed(saved: dict[str, Any], source: str) -> dict[str, Any]:
    """A config as a checkpoint (``source``) holds it (``to_dict()``), written by this or
    an earlier mafs: the keys added since at their defaults, so a run resumes across an
    upgrade that added a setting; ``saved`` as it is when it does not make a config."""
    try:
        return build(TrainConfig, flatten(saved, source)).value.to_dict()
    except (ConfigError, TypeError, ValueError):
        return saved


def load_config(
    path: str | Path | None,
    overrides: Sequence[str] = (),
    model: str | None = None,
    recipe: str = "paper",
) -> TrainConfig:
    """:func:`configure`'s config alone."""
    return configure(path, overrides, model, recipe=recipe).value


def segformer_recipe(recipe: str, overrides: Sequence[str] = ()) -> TrainConfig:
    """SegFormer's installed schedule ``recipe`` with the ``KEY=VALUE`` ``overrides``:
    what :func:`training.train_export.train_and_export` trains (and what ``mafs bench``
    fingerprints a model suite's model by)."""
    return load_config(None, overrides, model="segformer", recipe=recipe)


def dump(config: TrainConfig) -> str:
    assert is_dataclass(config)
    return yaml.safe_dump(config.to_dict(), sort_keys=False)
