"""Confusion matrix and IoU scores: hand-computed cases and an invariant."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mafs_tools.classes import IGNORE_INDEX
from mafs_tools.confusion import confusion_matrix, mean_iou, segmentation_scores


def test_counts_rows_truth_columns_prediction_and_skips_ignore() -> None:
    truth = np.array([[0, 0, 1], [1, 2, IGNORE_INDEX]], dtype=np.uint8)
    predicted = np.array([[0, 1, 1], [1, 2, 0]], dtype=np.uint8)
    matrix = confusion_matrix(predicted, truth, classes=3)
    np.testing.assert_array_equal(matrix, [[1, 1, 0], [0, 2, 0], [0, 0, 1]])
    scores = segmentation_scores(matrix)
    # IoU: class 0 = 1/2, class 1 = 2/3, class 2 = 1.
    assert scores.iou == (0.5, 2 / 3, 1.0)
    assert abs(scores.miou - (0.5 + 2 / 3 + 1.0) / 3) < 1e-12
    assert scores.pixel_accuracy == 4 / 5


def test_absent_classes_are_skipped_and_nothing_scores_zero() -> None:
    matrix = confusion_matrix(np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint8))
    assert segmentation_scores(matrix).iou == (1.0, None, None, None, None, None, None)
    assert mean_iou(matrix) == 1.0
    assert mean_iou(np.zeros((7, 7), np.int64)) == 0.0


@given(arrays(np.uint8, (6, 5), elements=st.sampled_from([0, 1, 2, 3, 255])))
def test_perfect_prediction_scores_one(truth: np.ndarray) -> None:
    matrix = confusion_matrix(truth, truth, classes=4)
    assert matrix.sum() == int((truth != 255).sum())
    if matrix.sum():
        assert mean_iou(matrix) == 1.0
        assert segmentation_scores(matrix).pixel_accuracy == 1.0
