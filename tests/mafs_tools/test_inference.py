"""The prefetching mask source of ``mafs localize --model``."""

from __future__ import annotations

import threading
import time

import numpy as np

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
            torch.nn.Conv2d(3, 2, 1), (torch.zeros(1, 3, 8, 8),), str(path),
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
