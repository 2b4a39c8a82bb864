"""Confusion matrices and IoU scores of label images: one implementation for the
simulator's segmenter errors, the training validation and any benchmark."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import NUM_CLASSES


def confusion_matrix(
    predicted: NDArray[np.integer], truth: NDArray[np.integer], classes: int = NUM_CLASSES
) -> NDArray[np.int64]:
    """(classes, classes) int64 pixel counts, rows = truth, columns = prediction.

    ``predicted`` and ``truth`` are label arrays of one shape; pixels where either is not
    a class id below ``classes`` (the ignore value 255, say) are skipped.
    """
    valid = (truth < classes) & (predicted < classes) & (truth >= 0) & (predicted >= 0)
    index = truth[valid].astype(np.int64) * classes + predicted[valid].astype(np.int64)
    return np.bincount(index, minlength=classes * classes).reshape(classes, classes)


@dataclass(frozen=True)
class SegmentationScores:
    """Scores of a confusion matrix; classes absent from truth and prediction are skipped."""

    miou: float
    """Mean IoU over the present classes (0 when none is present)."""
    pixel_accuracy: float
    iou: tuple[float | None, ...]
    """IoU per class id, None for a class absent from truth and prediction."""


def segmentation_scores(matrix: NDArray[np.int64]) -> SegmentationScores:
    """IoU per class, their mean and the pixel accuracy of a (C, C) confusion matrix."""
    m = np.asarray(matrix, dtype=np.float64)
    tp = np.diag(m)
    union = m.sum(0) + m.sum(1) - tp
    present = union > 0
    iou = np.divide(tp, union, out=np.zeros_like(tp), where=present)
    return SegmentationScores(
        miou=float(iou[present].mean()) if present.any() else 0.0,
        pixel_accuracy=float(tp.sum() / max(m.sum(), 1.0)),
        iou=tuple(float(v) if p else None for v, p in zip(iou, present, strict=True)),
    )


def mean_iou(matrix: NDArray[np.int64]) -> float:
    """Mean IoU over the classes present in truth or prediction (0 when none is)."""
    return segmentation_scores(matrix).miou
