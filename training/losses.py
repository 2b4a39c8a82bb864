"""Segmentation losses: cross-entropy or Focal, plus Dice or Lovasz-softmax, ignoring label
255."""

from __future__ import annotations

import torch
from torch.nn import functional as F

from mafs_tools.classes import IGNORE_INDEX


def dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Soft multi-class Dice loss over the valid pixels. logits (N, C, H, W), target (N, H, W)."""
    classes = logits.shape[1]
    valid = (target != IGNORE_INDEX).unsqueeze(1)
    probs = torch.softmax(logits, dim=1) * valid
    onehot = F.one_hot(target.clamp(0, classes - 1), classes).permute(0, 3, 1, 2) * valid
    intersection = (probs * onehot).sum((0, 2, 3))
    union = probs.sum((0, 2, 3)) + onehot.sum((0, 2, 3))
    return 1 - ((2 * intersection + eps) / (union + eps)).mean()


def lovasz_softmax_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Lovasz-softmax loss (Berman et al., CVPR 2018) over the batch's valid pixels: the
    convex surrogate of 1 - IoU, averaged over the classes present in ``target``; for
    one-hot predictions it equals the mean of 1 - IoU. logits (N, C, H, W), target
    (N, H, W); every class at once (a sort per class column). No labelled pixel: zero."""
    classes = logits.shape[1]
    labels = target.reshape(-1)
    valid = labels != IGNORE_INDEX
    if not bool(valid.any()):
        return logits.sum() * 0.0
    probs = torch.softmax(logits, dim=1).permute(0, 2, 3, 1).reshape(-1, classes)[valid]
    labels = labels[valid]
    foreground = F.one_hot(labels, classes).to(probs.dtype)  # (P, C)
    errors, order = torch.sort((foreground - probs).abs(), dim=0, descending=True)
    fg_sorted = torch.gather(foreground, 0, order)
    totals = fg_sorted.sum(0)
    intersection = totals - fg_sorted.cumsum(0)
    union = totals + (1 - fg_sorted).cumsum(0)
    jaccard = 1 - intersection / union
    gradient = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]], dim=0)
    per_class = (errors * gradient).sum(0)
    present = totals > 0
    return per_class[present].mean()


def focal_loss(
    logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None, gamma: float = 2.0
) -> torch.Tensor:
    ce = F.cross_entropy(logits, target, weight=weight, ignore_index=IGNORE_INDEX, reduction="none")
    pt = torch.exp(-ce)
    valid = target != IGNORE_INDEX
    return ((1 - pt) ** gamma * ce)[valid].mean() if valid.any() else ce.sum() * 0


def segmentation_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    kind: str = "ce+dice",
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """The sum of ``kind``'s terms (:data:`training.config.LOSS_PARTS` joined by ``+``:
    ``ce+dice``, ``ce+lovasz``, ``focal``, ...). A batch without a labelled pixel
    (all 255, e.g. a crop of padding) contributes zero, not NaN."""
    parts = kind.split("+")
    total = logits.sum() * 0.0
    if not bool((target != IGNORE_INDEX).any()):
        return total
    if "ce" in parts:
        total = total + F.cross_entropy(logits, target, weight=weight, ignore_index=IGNORE_INDEX)
    if "focal" in parts:
        total = total + focal_loss(logits, target, weight)
    if "dice" in parts:
        total = total + dice_loss(logits, target)
    if "lovasz" in parts:
        total = total + lovasz_softmax_loss(logits, target)
    return total
