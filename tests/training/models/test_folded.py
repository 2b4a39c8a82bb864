"""The folded SegFormer decode head gives the original model's logits."""

from __future__ import annotations

import pytest
import torch

from training.models import SegFormer, UNetVGG16
from training.models.folded import FoldedSegFormer, WithLabels, inference_graph


def _perturbed_segformer(seed: int) -> SegFormer:
    """A SegFormer whose decode-head statistics and biases are not the initial ones."""
    torch.manual_seed(seed)
    model = SegFormer(7)
    head = model.decode_head
    with torch.no_grad():
        head.batch_norm.running_mean.uniform_(-0.5, 0.5)
        head.batch_norm.running_var.uniform_(0.5, 2.0)
        head.batch_norm.weight.uniform_(0.5, 1.5)
        head.batch_norm.bias.uniform_(-0.2, 0.2)
        head.classifier.weight.normal_(0.0, 0.5)  # a trained classifier, not the ~0 start
        for mlp in head.linear_c:
            mlp.proj.bias.uniform_(-0.1, 0.1)
    return model.eval()


@pytest.mark.parametrize(("seed", "height", "width"), [(0, 64, 64), (1, 96, 160)])
def test_folded_head_gives_the_same_logits(seed: int, height: int, width: int) -> None:
    model = _perturbed_segformer(seed)
    folded = FoldedSegFormer(model)
    x = torch.randn(2, 3, height, width, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        expected = model(x)
        got = folded(x)
    assert got.shape == expected.shape == (2, 7, height, width)
    assert float(expected.abs().max()) > 1.0
    assert float((got - expected).abs().max()) < 1e-4
    # No 1,024-channel fusion left: one 1x1 convolution per stage, 256 outputs each.
    assert [conv.out_channels for conv in folded.decode_head.stages] == [256] * 4


def test_inference_graph_folds_only_segformer() -> None:
    assert isinstance(inference_graph(_perturbed_segformer(2)), FoldedSegFormer)
    unet = UNetVGG16(7)
    assert inference_graph(unet) is unet


def test_onnx_export_of_the_folded_model_gives_the_logits_at_any_size(tmp_path) -> None:
    """One export, run by ONNX Runtime at two sizes and batches: the original model's
    logits and their argmax as uint8 labels, every upsampling by a constant factor (what
    ONNX Runtime runs blocked); Segmenter.segment reads the labels."""
    import warnings

    import cv2
    import numpy as np
    import onnx
    import onnxruntime as ort

    from mafs_tools.inference import Segmenter

    model = _perturbed_segformer(3)
    path = tmp_path / "folded.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            WithLabels(FoldedSegFormer(model)), (torch.randn(1, 3, 64, 64),), str(path),
            input_names=["image"], output_names=["logits", "labels"], opset_version=17,
            dynamo=False, dynamic_axes={"image": {0: "b", 2: "h", 3: "w"},
                                        "logits": {0: "b", 2: "h", 3: "w"},
                                        "labels": {0: "b", 1: "h", 2: "w"}},
        )  # fmt: skip
    graph = onnx.load(str(path)).graph
    resizes = [node for node in graph.node if node.op_type == "Resize"]
    assert len(resizes) == 4
    assert all(len(node.input) == 3 for node in resizes)  # X, roi, scales: no sizes
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for seed, (batch, height, width) in enumerate([(1, 64, 64), (2, 96, 160)]):
        x = torch.randn(batch, 3, height, width, generator=torch.Generator().manual_seed(seed))
        with torch.no_grad():
            expected = model(x).numpy()
        got, labels = session.run(None, {"image": x.numpy()})
        assert got.shape == expected.shape == (batch, 7, height, width)
        assert float(np.abs(got - expected).max()) < 1e-4
        assert labels.dtype == np.uint8 and np.array_equal(labels, np.argmax(got, axis=1))
        assert np.mean(labels == np.argmax(expected, axis=1)) > 0.999
        assert len(np.unique(labels)) > 2
    segmenter = Segmenter(path)  # no model card: 512 x 512 input
    image = np.random.default_rng(1).integers(0, 256, (300, 200, 3), dtype=np.uint8)
    assert segmenter.labelled
    mask = segmenter.segment([image])[0]
    ids = np.argmax(segmenter.logits([image])[0], axis=0).astype(np.uint8)
    assert mask.shape == (300, 200) and len(np.unique(mask)) > 2
    assert np.array_equal(mask, cv2.resize(ids, (200, 300), interpolation=cv2.INTER_NEAREST))
