"""The dense SWA formulation, for checking the fast one: per particle, warp the distance
fields into a ``view_width``-pixel view at the particle's pose and sum them under every
pixel of the (resized) UAV mask. One OpenCV warp per particle and class: slow, exact.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from localization.maps import MODEL_CLASSES, SemanticMap, class_channel_lut
from localization.observation import DEFAULT_CLASS_WEIGHTS, centre_weights
from localization.state import Particles
from mafs_tools.camera import Camera, frame_to_map_affine
from mafs_tools.classes import uav_to_sat_lut


def dense_swa_costs(
    particles: Particles,
    mask: NDArray[np.uint8],
    camera: Camera,
    semantic_map: SemanticMap,
    view_width: int = 400,
    centre_weight: float = 1.0,
) -> NDArray[np.float64]:
    """(N,) cost per particle over every pixel of a ``view_width``-wide view."""
    import cv2

    view_height = max(1, round(view_width * mask.shape[0] / mask.shape[1]))
    size = (view_width, view_height)
    resized = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    ids = uav_to_sat_lut()[np.asarray(resized, dtype=np.intp)]
    channel = class_channel_lut()[ids]
    u, v = np.meshgrid(
        (np.arange(view_width) + 0.5) / view_width, (np.arange(view_height) + 0.5) / view_height
    )
    alpha = np.array([DEFAULT_CLASS_WEIGHTS.get(c, 1.0) for c in MODEL_CLASSES])
    weight = np.where(
        channel >= 0, centre_weights(u, v, centre_weight) * alpha[np.maximum(channel, 0)], 0.0
    )
    weight /= weight.sum()
    fields = semantic_map.fields.cpu().numpy()
    outside = float(semantic_map.outside_px)
    mpp = semantic_map.meters_per_pixel
    costs = np.empty(len(particles))
    cols, rows = particles.col.cpu().numpy(), particles.row.cpu().numpy()
    alts, yaws = particles.alt.cpu().numpy(), particles.yaw.cpu().numpy()
    for i in range(len(particles)):
        # +1: the fields carry a one-pixel border.
        affine = frame_to_map_affine(
            camera, view_width, view_height, cols[i] + 1, rows[i] + 1, alts[i], yaws[i], mpp
        )
        total = 0.0
        for c in range(len(MODEL_CLASSES)):
            where = channel == c
            if not where.any():
                continue
            warped = cv2.warpAffine(
                fields[c], affine, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT, borderValue=outside,
            )  # fmt: skip
            total += float(np.sum(warped[where] * weight[where]))
        costs[i] = total
    return costs


def reference_loop_costs(
    particles: Particles,
    mask: NDArray[np.uint8],
    camera: Camera,
    semantic_map: SemanticMap,
    resize: int = 400,
) -> NDArray[np.float64]:
    """The paper's reference code, transcribed for timing: a Python loop over particles,
    each cropping every class field around the particle, resizing the crops to 400 x 400
    (torch interpolate), multiplying by the one-hot UAV view rotated to the particle's
    yaw bin and summing. Used by ``benchmarks/swa_update.py`` as the baseline."""
    import cv2
    import torch.nn.functional as F

    resized = cv2.resize(mask, (resize, resize), interpolation=cv2.INTER_NEAREST)
    ids = uav_to_sat_lut()[np.asarray(resized, dtype=np.intp)]
    channel = class_channel_lut()[ids]
    onehot = torch.stack(
        [torch.from_numpy((channel == c).astype(np.float32)) for c in range(len(MODEL_CLASSES))]
    )
    rotated = []
    for k in range(100):  # 100 yaw bins of 3.6 degrees
        matrix = cv2.getRotationMatrix2D((resize / 2, resize / 2), -3.6 * k, 1.0)
        rotated.append(
            torch.stack(
                [
                    torch.from_numpy(cv2.warpAffine(o.numpy(), matrix, (resize, resize)))
                    for o in onehot
                ]
            )
        )
    bowl = torch.from_numpy(
        np.clip(
            cv2.distanceTransform(255 - _centre_dot(resize), cv2.DIST_L2, cv2.DIST_MASK_PRECISE),
            None,
            255,
        )
        + 1
    )
    fields = semantic_map.fields.to(torch.float64)
    tan_half = float(np.tan(np.radians(camera.hfov_deg) / 2))
    costs = np.empty(len(particles))
    for i in range(len(particles)):
        x, y = round(float(particles.col[i])), round(float(particles.row[i]))
        half = max(1, round(float(particles.alt[i]) * tan_half / semantic_map.meters_per_pixel))
        crop = fields[:, max(0, y - half) : y + half, max(0, x - half) : x + half]
        if crop.shape[1] < 2 or crop.shape[2] < 2:
            costs[i] = 0.0
            continue
        crop = F.interpolate(crop[None], size=(resize, resize), mode="nearest")[0] * bowl
        view = rotated[int((360 - float(particles.yaw[i]) + 1.8) / 3.6) % 100]
        total = torch.sum(view * crop) + 10
        costs[i] = float(resize * resize / (total * total))
    return costs


def _centre_dot(size: int) -> NDArray[np.uint8]:
    dot = np.zeros((size, size), dtype=np.uint8)
    dot[size // 2, size // 2] = 255
    return dot
