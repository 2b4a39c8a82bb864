"""``mafs export --quantize int8 --calibration DIR``: a real ONNX Runtime static
quantisation whose masks agree with the fp32 export."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch

from mafs_tools.cli.main import main
from mafs_tools.inference import Segmenter
from training.config import TrainConfig
from training.models import SegFormer

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")


def _blocks(rng: np.random.Generator, size: int) -> np.ndarray:
    """An RGB image of coloured 8-px blocks (structure for the model to respond to)."""
    colours = rng.integers(0, 256, size=(size // 8, size // 8, 3), dtype=np.uint8)
    return np.kron(colours, np.ones((8, 8, 1), dtype=np.uint8))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("quantize")
    torch.manual_seed(0)
    model = SegFormer(7).eval()
    config = TrainConfig(model="segformer", input_size=64)
    path = root / "model.pt"
    torch.save({"model": model.state_dict(), "config": config.to_dict()}, path)
    rng = np.random.default_rng(0)
    calibration = root / "calibration"
    calibration.mkdir()
    for index in range(8):
        cv2.imwrite(str(calibration / f"{index:03d}.png"), _blocks(rng, 64)[:, :, ::-1])
    return path


def test_int8_export_is_quantised_and_agrees_with_fp32(checkpoint: Path, capsys) -> None:
    calibration = checkpoint.parent / "calibration"
    code = main(
        ["export", str(checkpoint), "--quantize", "int8", "--calibration", str(calibration)]
    )
    assert code == 0
    int8 = checkpoint.with_name("model.int8.onnx")
    assert "int8, calibrated on" in capsys.readouterr().out
    card = json.loads(int8.with_name("model.int8.onnx.json").read_text())
    assert card["file"] == "model.int8.onnx" and card["input_size"] == [64, 64]
    assert card["format"] == "onnx" and card["model"] == "segformer"
    ops = {node.op_type for node in onnx.load(str(int8)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    assert not list(checkpoint.parent.glob(".*partial*"))
    rng = np.random.default_rng(1)  # held-out images, not the calibration ones
    images = [_blocks(rng, 64) for _ in range(4)]
    fp32 = Segmenter(checkpoint.with_suffix(".onnx"))
    quantised = Segmenter(int8)
    logits_fp32 = fp32.logits(images)
    logits_int8 = quantised.logits(images)
    assert not np.array_equal(logits_fp32, logits_int8)  # it really is another model
    spread = float(logits_fp32.max() - logits_fp32.min())
    assert float(np.abs(logits_int8 - logits_fp32).mean()) < 0.05 * spread
    agree = np.mean(
        [
            np.mean(a == b)
            for a, b in zip(fp32.segment(images), quantised.segment(images), strict=True)
        ]
    )
    assert agree > 0.8


def test_quantize_needs_onnx_and_a_calibration_folder(checkpoint: Path, capsys) -> None:
    assert main(["export", str(checkpoint), "--quantize", "int8"]) == 2
    assert "--calibration" in capsys.readouterr().err
    args = ["export", str(checkpoint), "--format", "torchscript", "--quantize", "int8"]
    assert main([*args, "--calibration", str(checkpoint.parent)]) == 2
    assert "--format onnx" in capsys.readouterr().err
    empty = checkpoint.parent / "empty"
    empty.mkdir()
    assert main(["export", str(checkpoint), "--quantize", "int8", "--calibration", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "no .png/.jpg images" in err and len(err.strip().splitlines()) == 1
