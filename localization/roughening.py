"""Roughening: jitter after resampling, so that copies of one particle move apart.

Gordon's scheme: each dimension gets Gaussian jitter proportional to the cloud's spread
in it, ``K * spread * N^(-1/4)``, never below a floor (a converged cloud would otherwise
stop exploring its neighbourhood) and, for the altitude, never above the barometer's
error per frame when one is known.
"""

from __future__ import annotations

import torch

from localization.config import RougheningConfig
from localization.state import Particles


def circular_std_deg(yaw: torch.Tensor) -> float:
    """Circular standard deviation of (N,) angles in degrees, degrees."""
    rad = torch.deg2rad(yaw)
    r = torch.sqrt(torch.cos(rad).mean() ** 2 + torch.sin(rad).mean() ** 2).clamp(1e-9, 1.0)
    return float(torch.rad2deg(torch.sqrt(-2 * torch.log(r))))


def roughen(
    particles: Particles,
    settings: RougheningConfig,
    meters_per_pixel: float,
    generator: torch.Generator,
    max_alt_m: float | None = None,
) -> Particles:
    """``particles`` with jitter proportional to their spread in each dimension
    (horizontal working px, altitude m, yaw deg), at least the ``settings`` minimums;
    the altitude jitter is at most ``max_alt_m`` metres when given. Weights unchanged."""
    n = len(particles)
    factor = settings.constant * n ** (-1 / 4)
    if n < 2:
        return particles
    sigma_xy = max(
        factor * float(torch.std(particles.col) + torch.std(particles.row)) / 2,
        settings.min_m / meters_per_pixel,
    )
    sigma_alt = max(factor * float(torch.std(particles.alt)), settings.min_alt_m)
    if max_alt_m is not None:
        sigma_alt = min(sigma_alt, max_alt_m)
    sigma_yaw = max(factor * circular_std_deg(particles.yaw), settings.min_yaw_deg)

    def normal() -> torch.Tensor:
        return torch.randn(n, generator=generator, device=particles.device)

    return particles.replace(
        col=particles.col + normal() * sigma_xy,
        row=particles.row + normal() * sigma_xy,
        alt=(particles.alt + normal() * sigma_alt).clamp(min=10.0),
        yaw=torch.remainder(particles.yaw + normal() * sigma_yaw, 360.0),
    )
