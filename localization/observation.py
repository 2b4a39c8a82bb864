"""A UAV semantic mask turned into what the measurement models need: sample points.

The mask is sampled on a regular grid of about ``samples`` points (a quadrature of the
dense comparison over all view pixels). Each point carries its ground offset from the
nadir point per metre of height, in the camera frame (``right``, ``forward``), its class
channel and its weight: the class weight alpha times the centre weighting.

A soft mask (:class:`~mafs_tools.masks.SoftMask`: the segmenter's class probabilities)
gives a grid position one point per likely channel, each weighted by that channel's
probability, so that the cost sums the *expected* distance of the position under the
segmenter's posterior; a one-hot soft mask gives exactly the hard mask's points.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from localization.maps import MODEL_CLASSES, class_channel_lut
from mafs_tools.camera import Camera
from mafs_tools.classes import SemanticClass, uav_to_sat_lut
from mafs_tools.errors import InputError
from mafs_tools.masks import Mask, SoftMask, mask_ids

DEFAULT_CLASS_WEIGHTS: dict[SemanticClass, float] = {
    SemanticClass.GROUND: 0.6,
    SemanticClass.BUILDING: 1.0,
    SemanticClass.ROAD: 1.0,
    SemanticClass.VEGETATION: 0.8,
    SemanticClass.WATER: 1.0,
}
"""alpha per satellite class: open ground is the least distinctive."""

SOFT_MIN_SHARE = 0.1
"""Smallest probability of a channel at a soft mask's grid position that gets its own
point; smaller ones are dropped and the rest renormalised (a position then has at most
9 points, in practice 1-2: the observation stays within ~1.5x of a hard mask's size)."""


@dataclass(frozen=True)
class Observation:
    """(K,) tensors: ``right``/``forward`` ground offsets per metre of height, ``channel``
    (int64) into the map's fields, ``weight`` summing to 1; ``values``: (K,) float32 gray
    levels of an RGB frame at the points (for the RGB baselines, else empty)."""

    right: torch.Tensor
    forward: torch.Tensor
    channel: torch.Tensor
    weight: torch.Tensor
    values: torch.Tensor
    coverage: float
    """Share of the sampled points that carry a usable class (not ignore)."""

    def __len__(self) -> int:
        return int(self.right.shape[0])


def grid_points(
    width: int, height: int, samples: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Regular grid of about ``samples`` pixel positions (x, y; pixel-edge units) in a frame."""
    nx = max(2, round(math.sqrt(samples * width / height)))
    ny = max(2, round(samples / nx))
    x = (np.arange(nx) + 0.5) / nx * width
    y = (np.arange(ny) + 0.5) / ny * height
    gx, gy = np.meshgrid(x, y)
    return gx.reshape(-1), gy.reshape(-1)


def frame_offsets(
    x: NDArray[np.float64], y: NDArray[np.float64], width: int, height: int, hfov_deg: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ground offsets (right, forward) per metre of height of frame positions ``x``, ``y``
    (pixel-edge units) in a ``width`` x ``height`` frame of a nadir camera."""
    tan_half = math.tan(math.radians(hfov_deg) / 2)
    right = (x / width - 0.5) * 2 * tan_half
    forward = -(y / height - 0.5) * 2 * tan_half * height / width
    return right, forward


def centre_weights(
    u: NDArray[np.float64], v: NDArray[np.float64], centre_weight: float
) -> NDArray[np.float64]:
    """Weight of frame positions ``u``, ``v`` (0..1 across the width and the height):
    ``1 + centre_weight`` at the centre falling linearly to 1 at the corners."""
    radius = np.hypot((u - 0.5) * 2, (v - 0.5) * 2) / math.sqrt(2)
    return 1.0 + centre_weight * (1.0 - radius)


def _geometry(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    width: int,
    height: int,
    camera: Camera,
    centre_weight: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    right, forward = frame_offsets(x, y, width, height, camera.hfov_deg)
    return right, forward, centre_weights(x / width, y / height, centre_weight)


def soft_channels(
    probabilities: NDArray[np.float32], u: NDArray[np.float64], v: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.int64], NDArray[np.float64]]:
    """The likely field channels at frame positions ``u``, ``v`` (0..1 across the width
    and the height) of (C, h, w) ``mafs-uav`` class ``probabilities``: (M,) position
    index, (M,) channel and (M,) share, the shares of each position summing to 1 over
    its usable channels of probability >= :data:`SOFT_MIN_SHARE` (UAV classes that map
    to one channel, roof and building, add up first). Positions with no such channel
    have no entry."""
    classes, height, width = probabilities.shape
    rows = np.minimum((v * height).astype(np.intp), height - 1)
    cols = np.minimum((u * width).astype(np.intp), width - 1)
    sampled = probabilities[:, rows, cols].astype(np.float64)  # (C, K)
    channel_of = class_channel_lut()[uav_to_sat_lut()[np.arange(classes)]]
    per_channel = np.zeros((len(MODEL_CLASSES), len(u)))
    for cls, channel in enumerate(channel_of):
        if channel >= 0:
            per_channel[channel] += sampled[cls]
    per_channel = np.where(per_channel >= SOFT_MIN_SHARE, per_channel, 0.0).T  # (K, channels)
    total = per_channel.sum(axis=1, keepdims=True)
    per_channel = np.divide(per_channel, total, out=np.zeros_like(per_channel), where=total > 0)
    point, channel = np.nonzero(per_channel)
    return point, channel.astype(np.int64), per_channel[point, channel]


def observation_from_mask(
    mask: Mask,
    camera: Camera,
    samples: int = 1024,
    class_weights: Mapping[SemanticClass, float] | None = None,
    centre_weight: float = 1.0,
    device: str | torch.device = "cpu",
) -> Observation:
    """Sample points of a (H, W) UAV mask (``mafs-uav`` ids), or of a soft mask's class
    probabilities (see the module), seen by ``camera``."""
    ids = mask_ids(mask)
    if ids.ndim != 2:
        raise InputError(f"a UAV mask must be (H, W) class ids, got shape {ids.shape}")
    height, width = ids.shape
    if abs(height / width - camera.aspect) > 0.02:
        raise InputError(
            f"mask of {width}x{height} px does not match the camera's "
            f"{camera.width}x{camera.height} aspect"
        )
    x, y = grid_points(width, height, samples)
    if isinstance(mask, SoftMask):
        point, channel, share = soft_channels(mask.probabilities, x / width, y / height)
    else:
        sat = uav_to_sat_lut()[
            ids[np.minimum(y.astype(int), height - 1), np.minimum(x.astype(int), width - 1)]
        ]
        point, channel, share = np.arange(len(x)), class_channel_lut()[sat], np.ones(len(x))
    usable = channel >= 0
    right, forward, centre = _geometry(x, y, width, height, camera, centre_weight)
    weights = class_weights or DEFAULT_CLASS_WEIGHTS
    alpha = np.array([weights.get(c, 1.0) for c in MODEL_CLASSES])
    w = np.where(usable, centre[point] * alpha[np.maximum(channel, 0)] * share, 0.0)
    keep = usable & (w > 0)
    if not keep.any():
        raise InputError("the mask has no usable pixels (all ignore)")
    w = w[keep] / w[keep].sum()
    point = point[keep]

    def tensor(values: NDArray[np.generic], dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(values), dtype=dtype, device=device)

    return Observation(
        tensor(right[point], torch.float32),
        tensor(forward[point], torch.float32),
        tensor(channel[keep], torch.int64),
        tensor(w, torch.float32),
        torch.empty(0, device=device),
        len(np.unique(point)) / len(x),
    )


def observation_from_gray(
    gray: NDArray[np.uint8],
    camera: Camera,
    samples: int = 1024,
    centre_weight: float = 0.0,
    device: str | torch.device = "cpu",
) -> Observation:
    """Sample points of a (H, W) grayscale frame for the RGB baselines (NCC, hist, MI)."""
    import cv2

    height, width = gray.shape
    x, y = grid_points(width, height, samples)
    nx = len(np.unique(x))
    ny = len(x) // nx
    # Area-average the frame onto the grid so each point sees its cell, not one pixel.
    small = cv2.resize(gray.astype(np.float32), (nx, ny), interpolation=cv2.INTER_AREA).reshape(-1)
    right, forward, centre = _geometry(x, y, width, height, camera, centre_weight)
    return Observation(
        torch.as_tensor(right, dtype=torch.float32, device=device),
        torch.as_tensor(forward, dtype=torch.float32, device=device),
        torch.zeros(len(x), dtype=torch.int64, device=device),
        torch.as_tensor(centre / centre.sum(), dtype=torch.float32, device=device),
        torch.as_tensor(small, dtype=torch.float32, device=device),
        1.0,
    )
