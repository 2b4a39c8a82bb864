"""The segmenter's error model scaled by one number (a quality sweep's level)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mafs_tools.confusion import confusion_matrix, mean_iou
from mafs_tools.errors import ConfigError
from mafs_tools.simulate.disagreement import (
    SEGMENTER_KNOBS,
    preset,
    segmentation_errors,
    with_segmenter_error,
)

PAPER = preset("paper").value


def _view(seed: int = 0) -> np.ndarray:
    """(135, 240) UAV labels: blocks of every class on ground, like a town from 200 m."""
    rng = np.random.default_rng(seed)
    view = np.zeros((135, 240), dtype=np.uint8)
    for _ in range(40):
        row, col = rng.integers(0, 120), rng.integers(0, 220)
        height, width = rng.integers(5, 30, size=2)
        view[row : row + height, col : col + width] = rng.integers(1, 7)
    return view


def _miou(error: float, seed: int = 0) -> float:
    view = _view(seed)
    rng = np.random.default_rng(seed)
    mask = segmentation_errors(view, 200.0, 0.75, with_segmenter_error(PAPER, error), rng)
    return mean_iou(confusion_matrix(mask, view))


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 9.99))
def test_a_level_scales_the_segmenter_knobs_and_keeps_the_rest(error: float) -> None:
    scaled = with_segmenter_error(PAPER, error)
    for f in fields(PAPER):
        before, after = getattr(PAPER, f.name), getattr(scaled, f.name)
        if f.name in SEGMENTER_KNOBS:
            assert after == pytest.approx(before * error)
        else:
            assert after == before, f.name  # the world, the blobs' size and the sensors
    assert with_segmenter_error(PAPER, 1.0) == PAPER


def test_level_0_is_a_perfect_segmenter_and_higher_levels_are_worse() -> None:
    view = _view()
    rng = np.random.default_rng(0)
    perfect = segmentation_errors(view, 200.0, 0.75, with_segmenter_error(PAPER, 0.0), rng)
    np.testing.assert_array_equal(perfect, view)
    scores = [_miou(error) for error in (0.5, 1.0, 2.0, 4.0)]
    assert scores == sorted(scores, reverse=True) and len(set(scores)) == 4, scores
    assert scores[0] > 0.8 and scores[-1] < 0.6


def test_a_level_that_would_confuse_the_whole_frame_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"confusion_share 1\.2 .* below 10"):
        with_segmenter_error(PAPER, 12.0)
    with pytest.raises(ConfigError, match="finite scale >= 0"):
        with_segmenter_error(PAPER, -1.0)
