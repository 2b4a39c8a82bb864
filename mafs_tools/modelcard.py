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
from typing import Any, TypeGuard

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
class Validation:
    """How the exported model scored on its validation set (the best epoch of training).

    ``confusion_matrix``: (C, C) pixel counts, rows = truth, columns = the model's argmax,
    over the card's class ids; ``class_iou``: IoU per class id, None for a class absent
    from both; ``miou``: their mean over the present classes.
    """

    miou: float
    class_iou: tuple[float | None, ...]
    confusion_matrix: tuple[tuple[int, ...], ...]
    epoch: int | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "miou": self.miou,
            "class_iou": list(self.class_iou),
            "confusion_matrix": [list(row) for row in self.confusion_matrix],
            "epoch": self.epoch,
        }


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
    validation: Validation | None = None
    """The validation scores and confusion matrix, when the checkpoint carried them."""

    def to_json(self) -> dict[str, Any]:
        obj = asdict(self)
        obj["input_size"] = list(self.input_size) if self.input_size is not None else None
        obj["mean"], obj["std"] = list(self.mean), list(self.std)
        obj["validation"] = self.validation.to_json() if self.validation is not None else None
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
    if obj.get("validation") is not None:
        fields["validation"] = parse_validation(path, obj["validation"], fields.get("num_classes"))
    return ModelCard(**fields)


def _number(value: Any) -> TypeGuard[float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def parse_validation(path: Path, obj: Any, num_classes: int | None = None) -> Validation:
    """The card's ``validation``: ``miou`` in [0, 1], ``class_iou`` (C values in [0, 1] or
    null) and a (C, C) ``confusion_matrix`` of non-negative integers, C the card's
    ``num_classes`` when it gives one."""
    where = f"{path}: validation"
    if not isinstance(obj, dict):
        raise FormatError(f"{where} must be a JSON object")
    unknown = sorted(set(obj) - {"miou", "class_iou", "confusion_matrix", "epoch"})
    if unknown:
        raise FormatError(f"{where} has unknown fields {', '.join(unknown)}")
    matrix: list[Any] = (
        obj["confusion_matrix"] if isinstance(obj.get("confusion_matrix"), list) else []
    )
    size = len(matrix)
    if not (
        1 <= size <= 255
        and all(isinstance(row, list) and len(row) == size for row in matrix)
        and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for r in matrix for v in r
        )
    ):
        raise FormatError(f"{where}.confusion_matrix must be a square list of pixel counts")
    if num_classes is not None and size != num_classes:
        raise FormatError(
            f"{where}.confusion_matrix is {size}x{size}, the model has {num_classes} classes"
        )
    iou: list[Any] = obj["class_iou"] if isinstance(obj.get("class_iou"), list) else []
    if not (len(iou) == size and all(v is None or (_number(v) and 0 <= v <= 1) for v in iou)):
        raise FormatError(f"{where}.class_iou must be {size} IoU values in [0, 1] or null")
    miou, epoch = obj.get("miou"), obj.get("epoch")
    if not (_number(miou) and 0 <= miou <= 1):
        raise FormatError(f"{where}.miou must be a number in [0, 1], got {miou!r}")
    if epoch is not None and not (
        isinstance(epoch, int) and not isinstance(epoch, bool) and epoch >= 0
    ):
        raise FormatError(f"{where}.epoch must be a non-negative integer, got {epoch!r}")
    return Validation(
        float(miou),
        tuple(None if v is None else float(v) for v in iou),
        tuple(tuple(row) for row in matrix),
        epoch,
    )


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


def read_validation(path: str | Path) -> Validation:
    """A validation file on its own (a route's ``labels/confusion.json``): the JSON of a
    model card's ``validation``."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not a readable JSON validation file ({exc})") from None
    return parse_validation(path, obj)


def write_validation(path: str | Path, validation: Validation) -> Path:
    """Write ``validation`` atomically at ``path`` (read back by :func:`read_validation`)."""
    return atomic_write_json(Path(path), validation.to_json())
