"""Export a checkpoint to ONNX or TorchScript, and check the export against PyTorch.

Both exports take any batch size and any input size (multiples of 32); the check runs
the export and the PyTorch model on the same random sample and reports the largest
absolute difference of the logits (it must be below ``tolerance``, 1e-4). An ONNX export
also outputs ``labels``, the class ids (argmax of the logits), computed in the graph.

Each format gets its own file and its own model card (:mod:`mafs_tools.modelcard`):
``best.pt`` -> ``best.onnx`` + ``best.onnx.json``, or ``best.torchscript.pt`` +
``best.torchscript.pt.json``. An export never writes onto its checkpoint.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mafs_tools.dataset.atomic import atomic_path
from mafs_tools.dataset.guard import check_output_apart
from mafs_tools.errors import CheckpointError, InputError, MafsError
from mafs_tools.modelcard import (
    ModelCard,
    Validation,
    card_path,
    parse_validation,
    write_model_card,
)
from training.config import TrainConfig, load_config
from training.data import MEAN, STD
from training.models.checkpoints import WeightsFile, load_weights, open_weights
from training.models.factory import build_model
from training.models.folded import WithLabels, inference_graph

SUFFIXES = {"onnx": ".onnx", "torchscript": ".torchscript.pt"}
"""File name ending of each export format, appended to the checkpoint's stem."""


LABEL_CLASSES_MAX = 256
"""An ONNX export of a model with at most this many classes also outputs ``labels``: the
(N, H, W) uint8 argmax of its logits, which :class:`mafs_tools.inference.Segmenter` reads."""


class ExportMismatchError(MafsError):
    """The exported model does not reproduce PyTorch's output."""


@dataclass(frozen=True)
class ExportResult:
    path: Path
    max_abs_difference: float
    tolerance: float
    source: str = ""
    """What the checkpoint was found to be (layout, model, classes)."""


def load_checkpoint(path: str | Path) -> tuple[torch.nn.Module, TrainConfig, WeightsFile]:
    """The model in ``path``: a mafs training checkpoint, or a bare state dict of a whole
    model in a layout :mod:`training.models.checkpoints` knows (the paper's released
    SegFormer-B0 or U-Net, a fine-tuned Hugging Face SegFormer). A bare state dict gets the
    model's default config with the class count read from its classifier."""
    weights = open_weights(path)
    if weights.config is not None:
        try:
            settings: dict[str, Any] = {**weights.config, "pretrained": None}
            config = TrainConfig(**settings)
        except (TypeError, MafsError) as exc:
            raise CheckpointError(f"{path}: mafs checkpoint with a bad config ({exc})") from None
    else:
        classes = weights.num_classes
        if classes is None:
            raise CheckpointError(
                f"{path}: {weights.describe()} has no classifier: export needs a whole model"
            )
        config = replace(
            load_config(None, model=weights.kind),
            num_classes=classes,
            variant=weights.variant,
            pretrained=None,
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_model(config)
    load_weights(model, weights, config.model, complete=True)
    return model.eval(), config, weights


def checkpoint_validation(weights: WeightsFile, num_classes: int) -> Validation | None:
    """The checkpoint's best validation (scores and confusion matrix) for the model card;
    None for a file without one (weights from elsewhere, a run never validated)."""
    if weights.validation is None:
        return None
    return parse_validation(weights.path, weights.validation, num_classes)


def export_target(checkpoint: str | Path, fmt: str, out: str | Path | None = None) -> Path:
    """Where ``export`` writes: ``out``, or the checkpoint's stem + the format's ending."""
    if fmt not in SUFFIXES:
        raise InputError(f"unknown export format {fmt!r}: use onnx or torchscript")
    checkpoint = Path(checkpoint)
    return Path(out) if out else checkpoint.with_name(checkpoint.stem + SUFFIXES[fmt])


def export(
    checkpoint: str | Path,
    fmt: str,
    out: str | Path | None = None,
    tolerance: float = 1e-4,
    opset: int = 17,
) -> ExportResult:
    """Write ``STEM.onnx`` or ``STEM.torchscript.pt`` and its model card beside the
    checkpoint (or at ``out``); refuses an output that is the checkpoint."""
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance must be a finite number above 0, got {tolerance}")
    checkpoint = Path(checkpoint)
    target = export_target(checkpoint, fmt, out)
    check_output_apart(target, [checkpoint])
    check_output_apart(card_path(target), [checkpoint])
    model, config, weights = load_checkpoint(checkpoint)
    size = config.input_size
    with atomic_path(target, suffix=".part" + (".onnx" if fmt == "onnx" else ".pt")) as partial:
        _write_graph(partial, fmt, model, config, opset)
        sample = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(1))
        with torch.no_grad():
            expected = model(sample).numpy()
        got = _run_export(partial, fmt, sample.numpy())
        difference = float(np.max(np.abs(expected - got)))
        if not difference <= tolerance:  # raising deletes the partial file
            raise ExportMismatchError(_mismatch(target, difference, tolerance))
    card = ModelCard(
        model=config.model, format=fmt, file=target.name, input_size=(size, size), mean=MEAN,
        std=STD, num_classes=config.num_classes, schema=config.schema, max_abs_difference=difference,
        validation=checkpoint_validation(weights, config.num_classes),
    )  # fmt: skip
    write_model_card(target, card)
    return ExportResult(target, difference, tolerance, weights.describe())


def _mismatch(target: Path, difference: float, tolerance: float) -> str:
    if not math.isfinite(difference):
        return (
            f"{target}: the export or PyTorch gives non-finite logits (NaN or infinity) on a "
            "random sample: the model is unusable"
        )
    return f"{target}: export differs from PyTorch by {difference:.2e} (> {tolerance:.0e})"


def _write_graph(
    path: Path, fmt: str, model: torch.nn.Module, config: TrainConfig, opset: int
) -> None:
    """The inference graph of ``model`` as ONNX or TorchScript at ``path``."""
    size = config.input_size
    graph = inference_graph(model)  # SegFormer's decode head folded (same logits)
    labelled = config.num_classes <= LABEL_CLASSES_MAX  # class ids as a second output
    example = torch.randn(1, 3, size, size, generator=torch.Generator().manual_seed(0))
    if fmt == "onnx":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                WithLabels(graph) if labelled else graph, (example,), str(path),
                input_names=["image"], output_names=["logits", "labels"][: 1 + labelled],
                dynamic_axes={
                    "image": {0: "batch", 2: "height", 3: "width"},
                    "logits": {0: "batch", 2: "height", 3: "width"},
                    "labels": {0: "batch", 1: "height", 2: "width"},
                },
                opset_version=opset, dynamo=False,
            )  # fmt: skip
    elif fmt == "torchscript":
        with torch.no_grad():
            traced = torch.jit.trace(graph, example, check_trace=False)
        traced.save(str(path))
    else:
        raise InputError(f"unknown export format {fmt!r}: use onnx or torchscript")


def export_int8(result: ExportResult, calibration: str | Path, limit: int = 32) -> Path:
    """Int8 static quantisation of the ONNX export ``result``: ``<stem>.int8.onnx`` beside
    it, with its own model card (the fp32 card's fields, this file's name)."""
    from dataclasses import replace

    from mafs_tools.modelcard import read_model_card
    from training.quantize import quantize_int8

    if result.path.suffix != ".onnx":
        raise InputError(f"{result.path}: int8 quantisation needs an ONNX export (--format onnx)")
    card = read_model_card(result.path)
    target = result.path.with_name(f"{result.path.stem}.int8.onnx")
    check_output_apart(card_path(target), [result.path])
    size = card.input_size or (512, 512)
    quantize_int8(result.path, target, Path(calibration), size, card.mean, card.std, limit)
    write_model_card(target, replace(card, file=target.name, max_abs_difference=None))
    return target


def _run_export(path: Path, fmt: str, batch: np.ndarray) -> np.ndarray:
    if fmt == "onnx":
        import onnxruntime as ort

        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return session.run(None, {session.get_inputs()[0].name: batch})[0]
    module = torch.jit.load(str(path))
    with torch.no_grad():
        return module(torch.from_numpy(batch)).numpy()
