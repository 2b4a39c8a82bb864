"""Intensity baselines on grayscale frames against the grayscale map (the paper's NCC,
HIST and MI comparisons), vectorised over particles like the SWA model.

Each samples the map at the observation's points for every particle and compares with
the frame's values at those points: ``(particles, obs, gray_map) -> (N,) cost``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from localization.models.measurement.projection import flat_index, project
from localization.observation import Observation
from localization.state import Particles

CHUNK = 4096


@dataclass(frozen=True)
class GrayMap:
    """(H, W) float32 gray levels (0..255) of the map on the working grid."""

    gray: torch.Tensor
    meters_per_pixel: float

    @classmethod
    def from_rgb(
        cls,
        rgb: NDArray[np.uint8],
        factor: int,
        meters_per_pixel: float,
        smooth_m: float = 0.0,
        device: str | torch.device = "cpu",
    ) -> GrayMap:
        """Gray map on the working grid (``factor`` x coarser than ``rgb``), smoothed by a
        Gaussian of ``smooth_m`` so it compares with area-averaged frame samples."""
        import cv2

        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if factor > 1:
            h, w = gray.shape[0] // factor, gray.shape[1] // factor
            gray = cv2.resize(
                gray[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA
            )
        gray = gray.astype(np.float32)
        if smooth_m > 0:
            gray = cv2.GaussianBlur(gray, (0, 0), smooth_m / meters_per_pixel)
        return cls(torch.as_tensor(gray, dtype=torch.float32, device=device), meters_per_pixel)


def sample_map(
    particles: Particles, obs: Observation, gray_map: GrayMap
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) map gray levels under the observation's points, and (N, K) on-map mask."""
    height, width = gray_map.gray.shape
    values, masks = [], []
    for chunk in particles.chunks(CHUNK):
        cols, rows = project(chunk, obs, gray_map.meters_per_pixel)
        index, inside = flat_index(cols, rows, width, height)
        values.append(torch.take(gray_map.gray.reshape(-1), index))
        masks.append(inside)
    return torch.cat(values), torch.cat(masks)


def _pearson(a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted Pearson correlation of each row of ``a`` (N, K) with ``b`` (K,).

    ``weight``: (N, K) non-negative weights per row."""
    w = weight / weight.sum(dim=1, keepdim=True).clamp_min(1e-12)
    ma = (w * a).sum(1, keepdim=True)
    mb = (w * b[None]).sum(1, keepdim=True)
    da, db = a - ma, b[None] - mb
    cov = (w * da * db).sum(1)
    var = (w * da * da).sum(1) * (w * db * db).sum(1)
    return cov / var.clamp_min(1e-12).sqrt()


def ncc_costs(particles: Particles, obs: Observation, gray_map: GrayMap) -> torch.Tensor:
    """1 - normalised cross-correlation of frame and map gray levels (0 best, 2 worst)."""
    values, inside = sample_map(particles, obs, gray_map)
    weight = inside.to(torch.float32) * obs.weight[None]
    ncc = _pearson(values, obs.values, weight)
    return 1.0 - ncc * inside.to(torch.float32).mean(1)


def _histograms(values: torch.Tensor, inside: torch.Tensor, bins: int) -> torch.Tensor:
    """(N, bins) normalised histograms of (N, K) gray levels (off-map points excluded)."""
    n = values.shape[0]
    b = (values.clamp(0, 255) * (bins / 256.0)).long().clamp_(max=bins - 1)
    flat = (torch.arange(n, device=values.device)[:, None] * bins + b).reshape(-1)
    hist = torch.zeros(n * bins, device=values.device)
    hist.index_add_(0, flat, inside.reshape(-1).to(torch.float32))
    hist = hist.reshape(n, bins)
    return hist / hist.sum(1, keepdim=True).clamp_min(1.0)


def hist_costs(
    particles: Particles, obs: Observation, gray_map: GrayMap, bins: int = 32
) -> torch.Tensor:
    """1 - NCC of the grayscale histograms of frame and map footprint (rotation-invariant)."""
    values, inside = sample_map(particles, obs, gray_map)
    map_hist = _histograms(values, inside, bins)
    frame_hist = _histograms(
        obs.values[None], torch.ones_like(obs.values[None], dtype=torch.bool), bins
    )[0]
    ncc = _pearson(map_hist, frame_hist, torch.ones_like(map_hist))
    return 1.0 - ncc


def mi_costs(
    particles: Particles, obs: Observation, gray_map: GrayMap, bins: int = 16
) -> torch.Tensor:
    """log(bins) - mutual information of frame and map gray levels (lower is better)."""
    values, inside = sample_map(particles, obs, gray_map)
    n, _k = values.shape
    bm = (values.clamp(0, 255) * (bins / 256.0)).long().clamp_(max=bins - 1)
    bf = (obs.values.clamp(0, 255) * (bins / 256.0)).long().clamp_(max=bins - 1)
    cell = bm * bins + bf[None]
    flat = (torch.arange(n, device=values.device)[:, None] * bins * bins + cell).reshape(-1)
    joint = torch.zeros(n * bins * bins, device=values.device)
    joint.index_add_(0, flat, inside.reshape(-1).to(torch.float32))
    joint = joint.reshape(n, bins, bins)
    joint = joint / joint.sum((1, 2), keepdim=True).clamp_min(1.0)
    pm = joint.sum(2, keepdim=True)
    pf = joint.sum(1, keepdim=True)
    ratio = joint / (pm * pf).clamp_min(1e-12)
    mi = torch.where(
        joint > 0, joint * torch.log(ratio.clamp_min(1e-12)), torch.zeros_like(joint)
    ).sum((1, 2))
    return math.log(bins) - mi
