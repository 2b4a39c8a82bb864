"""A UAV frame's segmentation as the localiser reads it: class ids, and optionally the
segmenter's class probabilities (a *soft mask*).

A hard mask is a plain (H, W) uint8 array of ``mafs-uav`` ids (``route/labels/``, or a
model's argmax). A :class:`SoftMask` carries the same ids plus the model's posterior over
the classes at its output resolution, so that SWA can score the *expected* distance of
each point under that posterior instead of the distance of its most likely class
(``localize.soft_masks``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import InputError


@dataclass(frozen=True)
class SoftMask:
    """``ids``: (H, W) uint8 ``mafs-uav`` class ids at the frame's size (the argmax);
    ``probabilities``: (C, h, w) float32 class probabilities (C = the model's classes,
    ``mafs-uav`` order; each pixel sums to 1) at the model's output size, which covers
    the same field of view as ``ids``."""

    ids: NDArray[np.uint8]
    probabilities: NDArray[np.float32]

    def __post_init__(self) -> None:
        if self.ids.ndim != 2 or self.ids.dtype != np.uint8:
            raise InputError(f"soft mask ids must be (H, W) uint8, got {self.ids.shape}")
        if self.probabilities.ndim != 3 or self.probabilities.shape[0] < 1:
            raise InputError(
                f"soft mask probabilities must be (C, h, w), got {self.probabilities.shape}"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the frame, as a hard mask's ``shape``."""
        return (int(self.ids.shape[0]), int(self.ids.shape[1]))


Mask: TypeAlias = NDArray[np.uint8] | SoftMask
"""A frame's segmentation: (H, W) uint8 class ids, or a :class:`SoftMask`."""


def mask_ids(mask: Mask) -> NDArray[np.uint8]:
    """(H, W) uint8 class ids of ``mask`` (a soft mask's argmax)."""
    return mask.ids if isinstance(mask, SoftMask) else mask


def softmax(logits: NDArray[np.float32], axis: int = 0) -> NDArray[np.float32]:
    """Softmax of float32 ``logits`` along ``axis`` (stable: the max is subtracted)."""
    shifted = logits - logits.max(axis=axis, keepdims=True)
    np.exp(shifted, out=shifted)
    shifted /= shifted.sum(axis=axis, keepdims=True)
    return shifted.astype(np.float32, copy=False)


__all__ = ["Mask", "SoftMask", "mask_ids", "softmax"]
