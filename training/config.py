"""Training configuration: typed dataclasses, loaded from YAML, overridable with key=value."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import yaml

from mafs_tools.errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclass
class StageConfig:
    """One stage of the schedule: epochs, batch size, whether the encoder is frozen."""

    name: str = "train"
    epochs: int = 1
    batch_size: int = 8
    freeze_encoder: bool = False


@dataclass
class TrainConfig:
    model: str = "segformer"
    """``segformer`` (SegFormer-B0) or ``unet`` (VGG16 U-Net)."""
    num_classes: int = 7
    input_size: int = 512
    batch_norm: bool = False
    """U-Net only: the vgg16_bn encoder."""
    stages: list[StageConfig] = field(default_factory=lambda: [StageConfig()])
    lr: float = 1e-4
    weight_decay: float = 1e-2
    warmup_epochs: float = 0.0
    loss: str = "ce+dice"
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
    pretrained: str | None = None
    """Path of ImageNet weights (torchvision VGG16 or Hugging Face mit-b0); none downloads."""
    schema: str = "mafs-uav"

    def __post_init__(self) -> None:
        self.stages = [s if isinstance(s, StageConfig) else StageConfig(**s) for s in self.stages]
        if self.model not in ("segformer", "unet"):
            raise ConfigError(f"model must be segformer or unet, got {self.model!r}")
        if not self.stages or any(s.epochs < 0 or s.batch_size < 1 for s in self.stages):
            raise ConfigError("each stage needs epochs >= 0 and batch_size >= 1")
        if self.input_size % 32:
            raise ConfigError(f"input_size must be a multiple of 32, got {self.input_size}")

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


def _coerce(value: str) -> Any:
    """YAML value of an override; numbers YAML 1.1 leaves as text (``1e-3``) become floats."""
    parsed = yaml.safe_load(value)
    if isinstance(parsed, str):
        try:
            return float(parsed)
        except ValueError:
            return parsed
    return parsed


def apply_override(data: dict[str, Any], key: str, raw: str) -> None:
    """Set ``data[a][b]...`` from ``a.b=value`` (list indices allowed: ``stages.0.epochs``)."""
    parts = key.split(".")
    target: Any = data
    for part in parts[:-1]:
        target = target[int(part)] if isinstance(target, list) else target.setdefault(part, {})
    last = parts[-1]
    if isinstance(target, list):
        target[int(last)] = _coerce(raw)
    else:
        target[last] = _coerce(raw)


def load_config(
    path: str | Path | None, overrides: list[str] | tuple[str, ...] = (), model: str | None = None
) -> TrainConfig:
    """A config from YAML (or the model's default file), with ``key=value`` overrides."""
    if path is None:
        path = CONFIG_DIR / ("segformer_b0_uav.yaml" if model != "unet" else "unet_vgg16_sat.yaml")
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: use key=value")
        try:
            apply_override(data, key.strip(), raw)
        except (IndexError, ValueError, TypeError) as exc:
            raise ConfigError(f"override {item!r}: {exc}") from None
    if model is not None:
        data["model"] = model
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown settings {', '.join(unknown)}")
    try:
        return TrainConfig(**data)
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def dump(config: TrainConfig) -> str:
    assert is_dataclass(config)
    return yaml.safe_dump(config.to_dict(), sort_keys=False)
