"""Export a checkpoint to ONNX or TorchScript, and check the export against PyTorch.

Both exports take any batch size and any input size (multiples of 32); the check runs
the export and the PyTorch model on the same random sample and reports the largest
absolute difference of the logits (it must be below ``tolerance``, 1e-4).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.errors import InputError, MafsError
from training.config import TrainConfig
from training.data import MEAN, STD
from training.trainer import build_model


class ExportMismatchError(MafsError):
    """The exported model does not reproduce PyTorch's output."""


@dataclass(frozen=True)
class ExportResult:
    path: Path
    max_abs_difference: float
    tolerance: float


def load_checkpoint(path: str | Path) -> tuple[torch.nn.Module, TrainConfig]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        config = TrainConfig(**{**state["config"], "pretrained": None})
    except (KeyError, TypeError, RuntimeError) as exc:
        raise InputError(f"{path}: not a mafs training checkpoint ({exc})") from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_model(config)
    model.load_state_dict(state["model"])
    return model.eval(), config


def export(
    checkpoint: str | Path,
    fmt: str,
    out: str | Path | None = None,
    tolerance: float = 1e-4,
    opset: int = 17,
) -> ExportResult:
    """Write ``model.onnx`` or ``model.pt`` (+ ``.json`` sidecar) next to the checkpoint."""
    model, config = load_checkpoint(checkpoint)
    checkpoint = Path(checkpoint)
    suffix = ".onnx" if fmt == "onnx" else ".pt"
    target = Path(out) if out else checkpoint.with_name(checkpoint.stem + suffix)
    size = config.input_size
    example = torch.randn(1, 3, size, size, generator=torch.Generator().manual_seed(0))
    partial = target.with_name(f".{target.name}.part{suffix}")
    if fmt == "onnx":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model, (example,), str(partial), input_names=["image"], output_names=["logits"],
                dynamic_axes={name: {0: "batch", 2: "height", 3: "width"} for name in ("image", "logits")},
                opset_version=opset, dynamo=False,
            )  # fmt: skip
    elif fmt == "torchscript":
        with torch.no_grad():
            traced = torch.jit.trace(model, example, check_trace=False)
        traced.save(str(partial))
    else:
        raise InputError(f"unknown export format {fmt!r}: use onnx or torchscript")
    sample = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = model(sample).numpy()
    got = _run_export(partial, fmt, sample.numpy())
    difference = float(np.max(np.abs(expected - got)))
    if not difference <= tolerance:
        partial.unlink(missing_ok=True)
        raise ExportMismatchError(
            f"{target}: export differs from PyTorch by {difference:.2e} (> {tolerance:.0e})"
        )
    partial.replace(target)
    atomic_write_json(
        target.with_suffix(".json"),
        {
            "model": config.model, "format": fmt, "input_size": [size, size], "mean": list(MEAN), "std": list(STD),
            "num_classes": config.num_classes, "schema": config.schema, "max_abs_difference": difference,
        },
    )  # fmt: skip
    return ExportResult(target, difference, tolerance)


def _run_export(path: Path, fmt: str, batch: np.ndarray) -> np.ndarray:
    if fmt == "onnx":
        import onnxruntime as ort

        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return session.run(None, {session.get_inputs()[0].name: batch})[0]
    module = torch.jit.load(str(path))
    with torch.no_grad():
        return module(torch.from_numpy(batch)).numpy()


def describe(path: str | Path) -> dict[str, object]:
    meta = Path(path).with_suffix(".json")
    return json.loads(meta.read_text(encoding="utf-8")) if meta.is_file() else {}
