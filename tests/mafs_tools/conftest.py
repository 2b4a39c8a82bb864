"""Real ONNX segmentation models, good and broken, built in the test with onnx.helper."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest


def _build(
    path: Path, nodes: list[Any], inputs: list[Any], outputs: list[Any], inits: list[Any]
) -> Path:
    import onnx
    from onnx import helper

    graph = helper.make_graph(nodes, path.stem, inputs, outputs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _variant(name: str) -> tuple[list[Any], list[Any], list[Any], list[Any]]:
    """(nodes, inputs, outputs, initializers) of a 1x1-convolution model variant."""
    from onnx import TensorProto as T
    from onnx import helper
    from onnx import numpy_helper as nh

    rng = np.random.default_rng(0)
    channels = {"onechan": 1}.get(name, 3)
    classes = {"c300": 300, "c5": 5}.get(name, 7)
    weight = nh.from_array(rng.normal(size=(classes, channels, 1, 1)).astype(np.float32), "W")
    shape: list[Any] = ["N", channels, "H", "W"]
    if name == "fixed64":
        shape = [1, 3, 64, 64]
    elif name == "batch1":
        shape = [1, 3, "H", "W"]
    image = helper.make_tensor_value_info("image", T.FLOAT, shape)
    logits = helper.make_tensor_value_info("logits", T.FLOAT, ["N", classes, "H", "W"])
    labels = helper.make_tensor_value_info("labels", T.UINT8, ["N", "H", "W"])
    conv = helper.make_node("Conv", ["image", "W"], ["logits"])
    argmax = [
        helper.make_node("ArgMax", ["logits"], ["ids"], axis=1, keepdims=0),
        helper.make_node("Cast", ["ids"], ["labels"], to=T.UINT8),
    ]
    if name == "rank2":
        pooled = [
            helper.make_node("Conv", ["image", "W"], ["c"]),
            helper.make_node("GlobalAveragePool", ["c"], ["p"]),
            helper.make_node("Flatten", ["p"], ["logits"]),
        ]
        flat = helper.make_tensor_value_info("logits", T.FLOAT, ["N", classes])
        return pooled, [image], [flat], [weight]
    if name == "nan":
        scale = nh.from_array(np.array(np.nan, np.float32), "s")
        nodes = [helper.make_node("Conv", ["image", "W"], ["c"])]
        nodes.append(helper.make_node("Mul", ["c", "s"], ["logits"]))
        return nodes, [image], [logits], [weight, scale]
    if name == "labels200":
        c200 = nh.from_array(np.array(200, np.uint8), "c200")
        nodes = [conv, *argmax[:1], helper.make_node("Cast", ["ids"], ["u"], to=T.UINT8)]
        nodes += [helper.make_node("Max", ["u", "c200"], ["labels"])]
        return nodes, [image], [logits, labels], [weight, c200]
    if name == "floatlabels":
        float_labels = helper.make_tensor_value_info("labels", T.FLOAT, ["N", "H", "W"])
        nodes = [conv, helper.make_node("ReduceMax", ["logits"], ["labels"], keepdims=0)]
        return nodes, [image], [logits, float_labels], [weight]
    if name == "int64input":
        image = helper.make_tensor_value_info("image", T.INT64, ["N", 3, "H", "W"])
        nodes = [helper.make_node("Cast", ["image"], ["f"], to=T.FLOAT)]
        nodes.append(helper.make_node("Conv", ["f", "W"], ["logits"]))
        return nodes, [image], [logits], [weight]
    if name == "badreshape":  # declares (N, 7, H, W) but cannot reshape a real batch
        target = nh.from_array(np.array([1, 7, 5, 5], np.int64), "shape")
        nodes = [helper.make_node("Conv", ["image", "W"], ["c"])]
        nodes.append(helper.make_node("Reshape", ["c", "shape"], ["logits"]))
        return nodes, [image], [logits], [weight, target]
    outputs = [logits, labels] if name in ("labelled", "batch1") else [logits]
    nodes = [conv, *argmax] if name in ("labelled", "batch1") else [conv]
    return nodes, [image], outputs, [weight]


def write_onnx_model(
    path: Path, variant: str = "good", card: dict[str, Any] | str | None = None
) -> Path:
    """Write the model ``variant`` (good, labelled, batch1, onechan, fixed64, rank2, nan,
    labels200, c300, c5, floatlabels, int64input, badreshape) and its card ``card``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _build(path, *_variant(variant))
    if card is not None:
        text = card if isinstance(card, str) else json.dumps(card)
        path.with_name(path.name + ".json").write_text(text)
    return path


@pytest.fixture
def onnx_model(tmp_path: Path) -> Callable[..., Path]:
    """Factory: ``onnx_model("nan", card={"input_size": [32, 32]})`` writes a real ONNX model
    (a 1x1 convolution to 7 class logits unless the variant breaks it) under tmp_path."""

    def factory(variant: str = "good", card: dict[str, Any] | str | None = None) -> Path:
        card = {"input_size": [32, 32]} if card is None else card
        return write_onnx_model(tmp_path / "models" / f"{variant}.onnx", variant, card)

    return factory


@pytest.fixture
def frame_folder(tmp_path: Path) -> Path:
    """Three 40 x 60 RGB PNG frames in tmp_path/frames."""
    from PIL import Image

    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)).save(
            folder / f"{i:06d}.png"
        )
    return folder
