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

from localization.measurement.projection import flat_index, project
from localization.observation import Observation
from localization.state import Particles

CHUNK = 4096


COVERAGE_MARGIN_M = 1.0
"""Map pixels this close to the edge of the imagery count as no data: resampling blends
the edge of an orthophoto with the black around it."""


@dataclass(frozen=True)
class GrayMap:
    """(H, W) float32 gray levels (0..255) of the map on the working grid, and (H, W) bool
    ``covered``: where the map has imagery. A point that falls where it has none is
    treated like a point off the map: it never takes part in a comparison."""

    gray: torch.Tensor
    meters_per_pixel: float
    covered: torch.Tensor | None = None
    """None: imagery everywhere."""

    @classmethod
    def from_rgb(
        cls,
        rgb: NDArray[np.uint8],
        factor: int,
        meters_per_pixel: float,
        smooth_m: float = 0.0,
        device: str | torch.device = "cpu",
        covered: NDArray[np.bool_] | None = None,
    ) -> GrayMap:
        """Gray map on the working grid (``factor`` x coarser than ``rgb``), smoothed by a
        Gaussian of ``smooth_m`` so it compares with area-averaged frame samples.

        ``covered``: (H, W) where ``rgb`` holds imagery (see
        :meth:`~mafs_tools.dataset.MapDir.read_image_and_coverage`); the smoothing then
        averages imagery only, and working pixels within :data:`COVERAGE_MARGIN_M` of
        no data are no data too."""
        import cv2

        gray: np.ndarray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        weight: np.ndarray = np.ones(gray.shape, np.float32)
        if covered is not None:
            weight = covered.astype(np.float32)
        if factor > 1:
            h, w = gray.shape[0] // factor, gray.shape[1] // factor
            size, crop = (w, h), (slice(0, h * factor), slice(0, w * factor))
            gray = cv2.resize(gray[crop] * weight[crop], size, interpolation=cv2.INTER_AREA)
            weight = cv2.resize(weight[crop], size, interpolation=cv2.INTER_AREA)
            gray = gray / np.maximum(weight, 1e-6)
        if smooth_m > 0:
            sigma = smooth_m / meters_per_pixel
            blurred = cv2.GaussianBlur(gray * weight, (0, 0), sigma)
            gray = blurred / np.maximum(cv2.GaussianBlur(weight, (0, 0), sigma), 1e-6)
        gray = np.where(weight > 0, gray, 0.0).astype(np.float32)
        mask = None
        if covered is not None:
            side = 2 * math.ceil(COVERAGE_MARGIN_M / meters_per_pixel) + 1
            inner = cv2.erode(
                (weight >= 1.0 - 1e-6).astype(np.uint8), np.ones((side, side), np.uint8)
            )
            mask = torch.as_tensor(inner > 0, device=device)
        return cls(
            torch.as_tensor(gray, dtype=torch.float32, device=device), meters_per_pixel, mask
        )


def sample_map(
    particles: Particles, obs: Observation, gray_map: GrayMap
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) map gray levels under the observation's points, and (N, K) mask of the
    points that fall on the map's imagery (on the map, and not on no data)."""
    height, width = gray_map.gray.shape
    gray = gray_map.gray.reshape(-1)
    covered = None if gray_map.covered is None else gray_map.covered.reshape(-1)
    values, masks = [], []
    for chunk in particles.chunks(CHUNK):
        cols, rows = project(chunk, obs, gray_map.meters_per_pixel)
        index, inside = flat_index(cols, rows, width, height)
        values.append(torch.take(gray, index))
        masks.append(inside if covered is None else inside & torch.take(covered, index))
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
    """1 - NCC of the grayscale histograms of frame and map footprint (rotation-invariant)
    times the share of the points on the map's imagery."""
    values, inside = sample_map(particles, obs, gray_map)
    map_hist = _histograms(values, inside, bins)
    frame_hist = _histograms(
        obs.values[None], torch.ones_like(obs.values[None], dtype=torch.bool), bins
    )[0]
    ncc = _pearson(map_hist, frame_hist, torch.ones_like(map_hist))
    return 1.0 - ncc * inside.to(torch.float32).mean(1)


def mi_costs(
    particles: Particles, obs: Observation, gray_map: GrayMap, bins: int = 16
) -> torch.Tensor:
    """log(bins) - mutual information of frame and map gray levels times the share of the
    points on the map's imagery (lower is better)."""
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
    # Weighted by the share of points on imagery, as NCC is: the mutual information of a
    # few points is large by chance, so a view mostly off the imagery must not win.
    return math.log(bins) - mi * inside.to(torch.float32).mean(1)
