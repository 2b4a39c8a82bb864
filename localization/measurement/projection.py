"""Where an observation's sample points fall on the map for every particle."""

from __future__ import annotations

import torch

from localization.observation import Observation
from localization.state import Particles


def project(
    particles: Particles, obs: Observation, meters_per_pixel: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) float32 map columns and rows (working grid, outer-corner convention).

    A point ``right``/``forward`` metres (per metre of height) from the nadir point lands
    ``alt * (right, forward)`` metres away, rotated by the particle's yaw: east =
    r cos(yaw) + f sin(yaw), north = -r sin(yaw) + f cos(yaw).
    """
    yaw = torch.deg2rad(particles.yaw)
    scale = particles.alt / meters_per_pixel
    a = (scale * torch.cos(yaw))[:, None]
    b = (scale * torch.sin(yaw))[:, None]
    r = obs.right[None, :]
    f = obs.forward[None, :]
    cols = particles.col[:, None] + a * r + b * f
    rows = particles.row[:, None] + b * r - a * f
    return cols, rows


def flat_index(
    cols: torch.Tensor, rows: torch.Tensor, width: int, height: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) int64 row-major pixel index and (N, K) bool "on the map" mask."""
    ci = torch.floor(cols).to(torch.int64)
    ri = torch.floor(rows).to(torch.int64)
    inside = (ci >= 0) & (ci < width) & (ri >= 0) & (ri < height)
    index = ri.clamp_(0, height - 1) * width + ci.clamp_(0, width - 1)
    return index, inside
