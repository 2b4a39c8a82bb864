"""Confusion matrix -> mIoU, per-class IoU and pixel accuracy."""

from __future__ import annotations

import torch

from mafs_tools.classes import IGNORE_INDEX


def update_confusion(
    matrix: torch.Tensor, logits: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """Add a batch to a (C, C) int64 matrix (rows = truth, columns = prediction)."""
    classes = matrix.shape[0]
    prediction = logits.argmax(1)
    valid = target != IGNORE_INDEX
    index = target[valid] * classes + prediction[valid]
    matrix += (
        torch.bincount(index, minlength=classes * classes)
        .reshape(classes, classes)
        .to(matrix.device)
    )
    return matrix


def scores(matrix: torch.Tensor) -> dict[str, object]:
    m = matrix.double()
    tp = torch.diag(m)
    union = m.sum(0) + m.sum(1) - tp
    present = union > 0
    iou = torch.where(present, tp / union.clamp_min(1), torch.full_like(tp, float("nan")))
    return {
        "miou": float(iou[present].mean()) if present.any() else 0.0,
        "pixel_accuracy": float(tp.sum() / m.sum().clamp_min(1)),
        "iou": [None if not p else round(float(v), 4) for v, p in zip(iou, present, strict=True)],
    }
