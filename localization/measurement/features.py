"""Feature baseline: ORB keypoints matched once per frame against the map's,
then for every particle the share of frame keypoints whose match lies where the particle
projects them (the inlier ratio). Cost: 1 - inlier ratio.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import NDArray

from localization.measurement.projection import project
from localization.observation import Observation, frame_offsets
from localization.state import Particles

if TYPE_CHECKING:
    import cv2

CHUNK = 2048
PATCH_PX = 31
"""Side of ORB's descriptor patch, pixels (OpenCV's default patchSize)."""


@dataclass(frozen=True)
class FeatureMap:
    """Keypoints of the map's working-grid gray image: (M, 2) positions, (M, 32) descriptors."""

    points: NDArray[np.float32]
    descriptors: NDArray[np.uint8]
    detector: str

    @classmethod
    def from_gray(
        cls,
        gray: NDArray[np.uint8],
        detector: str = "orb",
        tile: int = 512,
        per_tile: int = 400,
        covered: NDArray[np.bool_] | None = None,
    ) -> FeatureMap:
        """Detect in tiles so keypoints cover the whole map, not only its busiest corner.

        ``covered``: (H, W) where the map has imagery; no keypoint is taken whose
        descriptor patch (:data:`PATCH_PX`) reaches outside it (the edge of the imagery
        is a strong, meaningless corner)."""
        import cv2

        extractor = _extractor(detector, per_tile)
        allowed = None
        if covered is not None:
            kernel = np.ones((PATCH_PX, PATCH_PX), np.uint8)
            allowed = cv2.erode(covered.astype(np.uint8), kernel) * 255
        points, descriptors = [], []
        for y in range(0, gray.shape[0], tile):
            for x in range(0, gray.shape[1], tile):
                patch = gray[y : y + tile + 32, x : x + tile + 32]
                mask = None if allowed is None else allowed[y : y + tile + 32, x : x + tile + 32]
                kps, desc = extractor.detectAndCompute(patch, mask)
                if desc is None:
                    continue
                for kp, d in zip(kps, desc, strict=True):
                    if kp.pt[0] < tile and kp.pt[1] < tile:
                        points.append((kp.pt[0] + x + 0.5, kp.pt[1] + y + 0.5))
                        descriptors.append(d)
        return cls(
            np.asarray(points, dtype=np.float32).reshape(-1, 2),
            np.asarray(descriptors, dtype=np.uint8),
            detector,
        )


def _extractor(detector: str, features: int) -> cv2.Feature2D:
    """The keypoint detector and descriptor (OpenCV 5 moved AKAZE to contrib: ORB only)."""
    import cv2

    if detector == "orb":
        return cv2.ORB.create(nfeatures=features)
    raise ValueError(f"unknown detector {detector!r}: use orb")


@dataclass(frozen=True)
class FeatureObservation:
    """Frame keypoints as sample points, and the map keypoint matched to each."""

    obs: Observation
    matched: torch.Tensor
    """(K, M_k, 2) map positions of the ``M_k`` best map matches of each frame keypoint."""


def match_frame(
    gray: NDArray[np.uint8],
    feature_map: FeatureMap,
    hfov_deg: float,
    matches_per_point: int = 3,
    features: int = 500,
    device: str | torch.device = "cpu",
) -> FeatureObservation | None:
    """Detect the frame's keypoints and match them to the map's (Hamming, best k)."""
    import cv2

    kps, desc = _extractor(feature_map.detector, features).detectAndCompute(gray, None)
    if desc is None or len(kps) < 4 or len(feature_map.descriptors) < matches_per_point:
        return None
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    knn = matcher.knnMatch(desc, feature_map.descriptors, k=matches_per_point)
    height, width = gray.shape
    points, targets = [], []
    for kp, candidates in zip(kps, knn, strict=True):
        if len(candidates) < matches_per_point:
            continue
        points.append((kp.pt[0] + 0.5, kp.pt[1] + 0.5))
        targets.append([feature_map.points[m.trainIdx] for m in candidates])
    if not points:
        return None
    k = len(points)
    xy = np.asarray(points, dtype=np.float64)
    right, forward = frame_offsets(xy[:, 0], xy[:, 1], width, height, hfov_deg)
    obs = Observation(
        torch.tensor(right, dtype=torch.float32, device=device),
        torch.tensor(forward, dtype=torch.float32, device=device),
        torch.zeros(k, dtype=torch.int64, device=device),
        torch.full((k,), 1.0 / k, device=device),
        torch.empty(0, device=device),
        1.0,
    )
    return FeatureObservation(
        obs, torch.tensor(np.asarray(targets), dtype=torch.float32, device=device)
    )


def feature_costs(
    particles: Particles, frame: FeatureObservation, meters_per_pixel: float, radius_m: float = 4.0
) -> torch.Tensor:
    """(N,) 1 - share of frame keypoints whose match lies within ``radius_m`` of where the
    particle projects them."""
    radius_px = radius_m / meters_per_pixel
    costs = []
    for chunk in particles.chunks(CHUNK):
        cols, rows = project(chunk, frame.obs, meters_per_pixel)
        dx = cols[:, :, None] - frame.matched[None, :, :, 0]
        dy = rows[:, :, None] - frame.matched[None, :, :, 1]
        hit = ((dx * dx + dy * dy) <= radius_px * radius_px).any(dim=2)
        costs.append(1.0 - hit.to(torch.float32).mean(1))
    return torch.cat(costs)
