"""How many particles the next step needs: the paper's shrinking schedule and KLD-sampling."""

from __future__ import annotations

import math

import torch

from localization.config import AdaptiveConfig
from localization.state import Particles


def shrink(count: int, factor: float = 0.8, floor: int = 1000) -> int:
    """The paper's schedule: x4/5 per step, never below ``floor``."""
    return max(floor, round(count * factor))


def kld_count(
    particles: Particles,
    meters_per_pixel: float,
    bin_m: float = 10.0,
    bin_alt_m: float = 20.0,
    bin_yaw_deg: float = 10.0,
    epsilon: float = 0.05,
    z: float = 2.326,
    floor: int = 500,
    ceiling: int = 100_000,
) -> int:
    """KLD-sampling (Fox 2003): particles needed so that, with probability 1 - delta
    (``z`` its upper quantile, 2.326 for delta = 0.01), the KL divergence between the
    sample-based and the true posterior stays below ``epsilon``, given the number ``k`` of
    occupied (x, y, altitude, yaw) bins."""
    bins = torch.stack(
        [
            torch.floor(particles.col * meters_per_pixel / bin_m),
            torch.floor(particles.row * meters_per_pixel / bin_m),
            torch.floor(particles.alt / bin_alt_m),
            torch.floor(particles.yaw / bin_yaw_deg),
        ],
        dim=1,
    ).to(torch.int64)
    k = int(torch.unique(bins, dim=0).shape[0])
    if k <= 1:
        return floor
    a = 2.0 / (9.0 * (k - 1))
    needed = (k - 1) / (2.0 * epsilon) * (1.0 - a + math.sqrt(a) * z) ** 3
    return int(min(max(needed, floor), ceiling))


def next_count(
    count: int,
    particles: Particles,
    converged: bool,
    settings: AdaptiveConfig,
    ceiling: int,
    meters_per_pixel: float,
) -> int:
    """How many particles the resampling after this step draws, ``count`` before it:
    ``settings.scheme`` applied to a ``converged`` (or not) cloud, at most ``ceiling``
    with KLD-sampling, never below ``settings.min_particles`` (``fixed``: ``count``)."""
    if settings.scheme == "shrink" and (converged or not settings.shrink_after_convergence):
        return shrink(count, settings.shrink_factor, settings.min_particles)
    if settings.scheme == "kld":
        return kld_count(particles, meters_per_pixel, floor=settings.min_particles, ceiling=ceiling)
    return count


def mode_budget(
    masses: list[float], total: int, floor_share: float, keep: list[bool] | None = None
) -> list[int]:
    """Particles per group when resampling group by group: each group gets its mass
    share of ``total``, but every group of positive mass (and flagged in ``keep``, when
    given) gets at least ``floor_share x total`` (a weak mode is kept alive, not
    starved); groups of zero mass get none. The counts sum to ``total``."""
    if total <= 0 or not masses:
        return [0] * len(masses)
    floors = keep if keep is not None else [True] * len(masses)
    wanted = [
        (max(m, floor_share) if k else m) if m > 0 else 0.0
        for m, k in zip(masses, floors, strict=True)
    ]
    scale = sum(wanted)
    if scale <= 0:
        return [0] * len(masses)
    counts = [math.floor(total * w / scale) for w in wanted]
    order = sorted(range(len(masses)), key=lambda i: -(total * wanted[i] / scale - counts[i]))
    for i in order[: total - sum(counts)]:
        counts[i] += 1
    return counts
