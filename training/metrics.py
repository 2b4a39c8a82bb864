"""Validation scores: a running confusion matrix of a model's predictions
(:mod:`mafs_tools.confusion` computes it and its IoU scores)."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from mafs_tools.confusion import SegmentationScores, confusion_matrix, segmentation_scores


def update_confusion(
    matrix: NDArray[np.int64], logits: torch.Tensor, target: torch.Tensor
) -> NDArray[np.int64]:
    """Add a batch to a (C, C) int64 matrix (rows = truth, columns = prediction).

    ``logits``: (B, C, H, W); ``target``: (B, H, W) class ids, the ignore value skipped.
    """
    prediction = logits.argmax(1).cpu().numpy()
    matrix += confusion_matrix(prediction, target.cpu().numpy(), classes=matrix.shape[0])
    return matrix


def scores(matrix: NDArray[np.int64]) -> SegmentationScores:
    """mIoU, pixel accuracy and per-class IoU of a validation confusion matrix."""
    return segmentation_scores(matrix)
