"""The semantic map prepared once for the filter: working grid and distance fields.

The satellite ``label.png`` is reduced to a working grid of about ``resolution_m`` metres
per pixel (the views are compared at ~0.5-1 m per view pixel, so finer maps only cost
memory). For each class of the model, the distance (working pixels) to the nearest pixel
of that class is stored as uint8, clipped at ``clip_m``: a 7,600 x 7,600 px zoom-19 map
at 0.5 m/px costs 5 x 3,800 x 3,800 bytes = 72 MB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.errors import InputError
from mafs_tools.geo import MapGeoref

MODEL_CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass.GROUND,
    SemanticClass.BUILDING,
    SemanticClass.ROAD,
    SemanticClass.VEGETATION,
    SemanticClass.WATER,
)
"""The satellite classes the measurement compares (UAV roof -> building, vehicle -> road)."""


def class_channel_lut() -> NDArray[np.int64]:
    """(256,) map from a satellite class id to its channel in the fields (-1: not used)."""
    lut = np.full(256, -1, dtype=np.int64)
    for channel, cls in enumerate(MODEL_CLASSES):
        lut[int(cls)] = channel
    return lut


def downsample_labels(labels: NDArray[np.uint8], factor: int) -> NDArray[np.uint8]:
    """Majority class of each ``factor`` x ``factor`` block (ignore counts as ground)."""
    import cv2

    if factor == 1:
        return labels
    height, width = labels.shape[0] // factor * factor, labels.shape[1] // factor * factor
    shape = (width // factor, height // factor)
    votes = []
    for cls in MODEL_CLASSES:
        layer = (labels[:height, :width] == cls).astype(np.float32)
        votes.append(cv2.resize(layer, shape, interpolation=cv2.INTER_AREA))
    winner = np.argmax(np.stack(votes), axis=0)
    return np.asarray([int(c) for c in MODEL_CLASSES], dtype=np.uint8)[winner]


@dataclass(frozen=True)
class SemanticMap:
    """Distance fields of a semantic map on its working grid.

    ``fields``: (C, H + 2, W + 2) uint8 tensor, working pixels to the nearest pixel of each
    :data:`MODEL_CLASSES` class, clipped at ``clip_px``, with a one-pixel border holding
    the cost of a point off the map (``outside_px``); pixel (i, j) of the map is
    ``fields[:, j + 1, i + 1]``. ``labels``: (H, W) uint8 class ids of the working grid
    (numpy, for initialisation); ``georef``: the working grid.
    """

    fields: torch.Tensor
    labels: NDArray[np.uint8]
    georef: MapGeoref
    factor: int
    clip_px: int
    outside_px: int

    @classmethod
    def build(
        cls,
        labels: NDArray[np.uint8],
        georef: MapGeoref,
        resolution_m: float = 0.5,
        clip_m: float = 25.0,
        device: str | torch.device = "cpu",
        outside_penalty: float = 1.5,
    ) -> SemanticMap:
        """Prepare ``labels`` (satellite class ids on ``georef``'s grid).

        ``outside_penalty``: a view point off the map costs this many times ``clip_m``.
        """
        import cv2

        if labels.shape != (georef.height, georef.width):
            raise InputError(
                f"label map is {labels.shape[1]}x{labels.shape[0]}, georeference says "
                f"{georef.width}x{georef.height}"
            )
        factor = max(1, round(resolution_m / georef.meters_per_pixel))
        work = downsample_labels(
            np.where(labels == IGNORE_INDEX, 0, labels).astype(np.uint8), factor
        )
        grid = georef.with_size(work.shape[1], work.shape[0])
        if factor > 1:
            # The cropped remainder rows/columns shrink the bounds to whole blocks.
            west, north = georef.pixel_to_lonlat(0, 0)
            east, south = georef.pixel_to_lonlat(work.shape[1] * factor, work.shape[0] * factor)
            from mafs_tools.geo import Bounds

            grid = MapGeoref(
                work.shape[1],
                work.shape[0],
                Bounds(float(west), float(south), float(east), float(north)),
                georef.crs,
            )
        clip_px = int(min(255, max(2, round(clip_m / grid.meters_per_pixel))))
        outside_px = int(min(255, round(clip_px * outside_penalty)))
        height, width = work.shape
        fields = np.full((len(MODEL_CLASSES), height + 2, width + 2), outside_px, dtype=np.uint8)
        for channel, klass in enumerate(MODEL_CLASSES):
            present = work == klass
            if not present.any():
                fields[channel, 1:-1, 1:-1] = clip_px
                continue
            distance = cv2.distanceTransform(
                (~present).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
            )
            np.minimum(np.round(distance), clip_px, out=distance)
            fields[channel, 1:-1, 1:-1] = distance.astype(np.uint8)
        return cls(torch.from_numpy(fields).to(device), work, grid, factor, clip_px, outside_px)

    @property
    def interior(self) -> torch.Tensor:
        """(C, H, W) view of the fields without the border."""
        return self.fields[:, 1:-1, 1:-1]

    @property
    def meters_per_pixel(self) -> float:
        return self.georef.meters_per_pixel

    @property
    def nbytes(self) -> int:
        return int(self.fields.numel() * self.fields.element_size() + self.labels.nbytes)

    def to(self, device: str | torch.device) -> SemanticMap:
        return SemanticMap(
            self.fields.to(device),
            self.labels,
            self.georef,
            self.factor,
            self.clip_px,
            self.outside_px,
        )
