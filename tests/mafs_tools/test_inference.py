"""The prefetching mask source of ``mafs localize --model``."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from mafs_tools.inference import PrefetchingMasks


def test_prefetching_masks_compute_the_next_frame_in_a_worker() -> None:
    threads: dict[int, str] = {}

    def compute(index: int) -> np.ndarray:
        threads[index] = threading.current_thread().name
        time.sleep(0.01)
        return np.full((4, 5), index, dtype=np.uint8)

    masks = PrefetchingMasks(compute, count=6)
    try:
        for index in range(6):
            mask = masks(index)
            assert mask.shape == (4, 5) and int(mask[0, 0]) == index
        in_order = dict(threads)
        # Out of order: still the right mask.
        assert int(masks(2)[0, 0]) == 2
        assert int(masks(0)[0, 0]) == 0
    finally:
        masks.close()
    assert in_order[0] == "MainThread"
    assert all(in_order[i].startswith("mafs-segment") for i in range(1, 6))
    assert sorted(in_order) == list(range(6))  # no frame past the last one


def test_normalise_is_the_model_cards_formula(tmp_path) -> None:
    import warnings

    import torch

    from mafs_tools.inference import Segmenter

    path = tmp_path / "conv.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            torch.nn.Conv2d(3, 7, 1), (torch.zeros(1, 3, 8, 8),), str(path),
            input_names=["image"], output_names=["logits"], dynamo=False,
            dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}},
        )  # fmt: skip
    segmenter = Segmenter(path)  # no card: ImageNet statistics, 512 x 512
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (40, 60, 3), dtype=np.uint8) for _ in range(2)]
    expected = np.stack(
        [
            ((i.astype(np.float32) / 255 - segmenter.mean) / segmenter.std).transpose(2, 0, 1)
            for i in images
        ]
    )
    got = segmenter.normalise(images)
    assert got.shape == (2, 3, 40, 60) and got.dtype == np.float32
    assert np.abs(got - expected).max() < 1e-5
    assert np.abs(expected).max() > 2.0
    assert segmenter.preprocess(images).shape == (2, 3, 512, 512)


NAN = float("nan")
MODEL_CASES: dict[str, tuple[str, dict[str, object] | str, list[str]]] = {
    # name: (model variant, its card, what the one error line must name)
    "input of one channel": ("onechan", {}, ["onechan.onnx", "1-channel", "3-channel RGB"]),
    "fixed 64 x 64 input, card 32 x 32": ("fixed64", {}, ["64x64", "[32, 32]", "input_size"]),
    "fixed input, card of any size": ("fixed64", {"input_size": None}, ["64x64", "None"]),
    "int64 input": ("int64input", {}, ["int64input.onnx", "float32", "tensor(int64)"]),
    "rank-2 output": ("rank2", {}, ["rank2.onnx", "['N', 7]", "(N, C, H, W)"]),
    "300 classes": ("c300", {}, ["c300.onnx", "300 classes", "255"]),
    "5 classes": ("c5", {}, ["c5.onnx", "5 classes", "mafs-uav has 7"]),
    "card num_classes 5": ("good", {"num_classes": 5}, ["good.onnx", "num_classes 5"]),
    "labels output 200": ("labels200", {}, ["labels200.onnx", "[200]", "0..6"]),
    "float labels output": ("floatlabels", {}, ["floatlabels.onnx", "labels", "uint8"]),
    "NaN logits": ("nan", {}, ["nan.onnx", "non-finite logits"]),
    "fails at run time": ("badreshape", {}, ["badreshape.onnx", "fails on a (1, 3, 32, 32)"]),
    "card input_size 30000": ("good", {"input_size": [30000, 30000]}, ["good.onnx.json", "4096"]),
    "card input_size 0": ("good", {"input_size": [0, 32]}, ["good.onnx.json", "input_size"]),
    "card mean NaN": ("good", {"mean": [NAN, NAN, NAN]}, ["good.onnx.json", "mean", "finite"]),
    "card std infinite": ("good", '{"std": [Infinity, 1, 1]}', ["good.onnx.json", "std"]),
}


@pytest.mark.parametrize("name", list(MODEL_CASES))
def test_a_model_that_does_not_fit_is_refused_before_any_mask(
    name: str, tmp_path, onnx_model, frame_folder, refused
) -> None:
    variant, card, named = MODEL_CASES[name]
    if isinstance(card, dict):
        card = {"input_size": [32, 32], **card}
    model = onnx_model(variant, card=card)
    out = tmp_path / "masks"
    refused(["segment", model, frame_folder, "--out", out], [model.parent, frame_folder], *named)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("variant", ["good", "labelled", "batch1"])
def test_a_model_that_fits_gives_the_argmax_of_its_logits(variant: str, onnx_model) -> None:
    from mafs_tools.inference import Segmenter

    segmenter = Segmenter(onnx_model(variant))
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 256, (40, 60, 3), dtype=np.uint8) for _ in range(3)]
    masks = segmenter.segment(images)  # batch1: run one image at a time
    logits = np.concatenate([segmenter.logits([image]) for image in images])
    assert logits.shape == (3, 7, 32, 32)
    for mask, scores in zip(masks, logits, strict=True):
        expected = cv2.resize(
            np.argmax(scores, axis=0).astype(np.uint8), (60, 40), interpolation=cv2.INTER_NEAREST
        )
        assert mask.shape == (40, 60) and np.array_equal(mask, expected)
    assert len(np.unique(np.concatenate([m.ravel() for m in masks]))) > 2


@pytest.mark.parametrize("variant", ["good", "labelled"])
def test_a_soft_segmentation_is_the_softmax_of_the_logits_and_its_argmax(
    variant: str, onnx_model
) -> None:
    from mafs_tools.inference import Segmenter

    segmenter = Segmenter(onnx_model(variant))
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (40, 60, 3), dtype=np.uint8) for _ in range(2)]
    soft = segmenter.soft_segment(images)
    hard = segmenter.segment(images)
    for mask, ids, image in zip(soft, hard, images, strict=True):
        logits = segmenter.logits([image])[0].astype(np.float64)
        expected = np.exp(logits - logits.max(axis=0)) / np.exp(logits - logits.max(axis=0)).sum(0)
        assert mask.probabilities.shape == (7, 32, 32) and mask.shape == (40, 60)
        assert np.abs(mask.probabilities - expected).max() < 1e-5
        assert np.array_equal(mask.ids, ids)  # the same argmax as the hard masks


def test_a_routes_soft_mask_source_gives_soft_masks(shared_route, onnx_model) -> None:
    from mafs_tools.dataset import RouteDir
    from mafs_tools.inference import Segmenter
    from mafs_tools.masks import SoftMask

    route = RouteDir.open(shared_route)
    segmenter = Segmenter(onnx_model("good"))
    soft = segmenter.route_masks(route, prefetch=False, soft=True)(1)
    hard = segmenter.route_masks(route, prefetch=False)(1)
    assert isinstance(soft, SoftMask) and np.array_equal(soft.ids, hard)
