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
