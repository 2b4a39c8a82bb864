"""The model card: the JSON sidecar of an exported segmentation model.

``mafs export`` writes one card per exported file, named after the whole file name
(``best.onnx`` -> ``best.onnx.json``, ``best.torchscript.pt`` ->
``best.torchscript.pt.json``), so two exports of one checkpoint never share a card.
:mod:`mafs_tools.inference` reads it back through :func:`read_model_card`, which validates
every field; a card written by hand may leave out any field (defaults: ImageNet
statistics, 512 x 512, the ``mafs-uav`` schema).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mafs_tools.classes import SCHEMA_CLASSES, UAV_SCHEMA
from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.errors import FormatError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
FORMATS = ("onnx", "torchscript")
MAX_INPUT_SIDE = 4096
"""Largest ``input_size`` side a card may ask for, px: a batch of four 4096 x 4096 frames
is 0.8 GB of float32 input before the model's own activations."""


@dataclass(frozen=True)
class ModelCard:
    """What a consumer needs to run an exported model.

    ``input_size``: (height, width) in pixels the model is fed, or None for any size;
    ``mean`` / ``std``: per-channel RGB normalisation of ``x / 255``; ``schema``: the label
    schema of the output class ids; ``max_abs_difference``: the export's parity with PyTorch.
    """

    model: str = "unknown"
    format: str = "onnx"
    file: str | None = None
    input_size: tuple[int, int] | None = (512, 512)
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    num_classes: int | None = None
    schema: str = UAV_SCHEMA
    max_abs_difference: float | None = None

    def to_json(self) -> dict[str, Any]:
        obj = asdict(self)
        obj["input_size"] = list(self.input_size) if self.input_size is not None else None
        obj["mean"], obj["std"] = list(self.mean), list(self.std)
        return obj


def card_path(model: str | Path) -> Path:
    """The card of ``model``: its file name with ``.json`` appended."""
    model = Path(model)
    return model.with_name(model.name + ".json")


def _floats(path: Path, key: str, value: Any, positive: bool = False) -> tuple[float, float, float]:
    ok = isinstance(value, list) and len(value) == 3
    ok = ok and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok or (positive and min(value) <= 0):
        need = "three finite positive numbers" if positive else "three finite numbers"
        raise FormatError(f"{path}: {key} must be {need}, got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def parse_model_card(path: Path, obj: Any) -> ModelCard:
    """Validate the decoded JSON ``obj`` of the card at ``path``."""
    if not isinstance(obj, dict):
        raise FormatError(f"{path}: model card must be a JSON object")
    unknown = sorted(set(obj) - set(ModelCard.__dataclass_fields__))
    if unknown:
        raise FormatError(f"{path}: unknown model card fields {', '.join(unknown)}")
    fields: dict[str, Any] = {}
    for key in ("model", "file"):
        if key in obj:
            if not (isinstance(obj[key], str) or (key == "file" and obj[key] is None)):
                raise FormatError(f"{path}: {key} must be a string, got {obj[key]!r}")
            fields[key] = obj[key]
    if "format" in obj:
        if obj["format"] not in FORMATS:
            raise FormatError(f"{path}: format must be onnx or torchscript, got {obj['format']!r}")
        fields["format"] = obj["format"]
    if "input_size" in obj:
        size = obj["input_size"]
        if size is not None:
            ok = isinstance(size, list) and len(size) == 2
            if not ok or not all(
                isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_INPUT_SIDE
                for v in size
            ):
                raise FormatError(
                    f"{path}: input_size must be [height, width] in pixels (1..{MAX_INPUT_SIDE}) "
                    f"or null, got {size!r}"
                )
            size = (size[0], size[1])
        fields["input_size"] = size
    if "mean" in obj:
        fields["mean"] = _floats(path, "mean", obj["mean"])
    if "std" in obj:
        fields["std"] = _floats(path, "std", obj["std"], positive=True)
    if obj.get("num_classes") is not None:
        n = obj["num_classes"]
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 255:
            raise FormatError(f"{path}: num_classes must be an integer in 1..255, got {n!r}")
        fields["num_classes"] = n
    if "schema" in obj:
        if obj["schema"] not in SCHEMA_CLASSES:
            known = ", ".join(SCHEMA_CLASSES)
            raise FormatError(f"{path}: schema must be one of {known}, got {obj['schema']!r}")
        fields["schema"] = obj["schema"]
    if obj.get("max_abs_difference") is not None:
        d = obj["max_abs_difference"]
        if not isinstance(d, (int, float)) or isinstance(d, bool):
            raise FormatError(f"{path}: max_abs_difference must be a number, got {d!r}")
        fields["max_abs_difference"] = float(d)
    return ModelCard(**fields)


def read_model_card(model: str | Path) -> ModelCard:
    """The validated card of ``model``; the defaults when it has none.

    An older card named ``MODEL.json`` (the model's stem) is read when the new name is
    missing and that card does not describe another file.
    """
    model = Path(model)
    path = card_path(model)
    legacy = model.with_suffix(".json")
    if not path.is_file():
        if not legacy.is_file() or legacy == model:
            return ModelCard()
        path = legacy
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: model card is not valid JSON ({exc})") from None
    card = parse_model_card(path, obj)
    if path == legacy and card.file is not None and card.file != model.name:
        return ModelCard()
    return card


def write_model_card(model: str | Path, card: ModelCard) -> Path:
    """Write ``card`` atomically beside ``model``; returns the card's path."""
    return atomic_write_json(card_path(model), card.to_json())
