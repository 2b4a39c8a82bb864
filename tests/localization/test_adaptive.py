"""Particle-count schedules: KLD-sampling and shrinking."""

from __future__ import annotations

from collections.abc import Callable

import torch

from localization import adaptive, initial
from localization.maps import SemanticMap


def test_kld_needs_more_particles_for_a_wider_cloud(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    smap = tiny_map
    wide = initial.uniform(5000, smap, (100, 300), seeded())
    tight = initial.prior(
        5000,
        smap,
        (100, 300),
        seeded(),
        pose=initial.PriorPose(col=150, row=100, alt=200, yaw=30),
        sigma_m=2,
        sigma_alt_m=2,
        sigma_yaw_deg=2,
    )
    assert adaptive.kld_count(wide, smap.meters_per_pixel) > adaptive.kld_count(
        tight, smap.meters_per_pixel
    )
    assert adaptive.shrink(5000) == 4000 and adaptive.shrink(1100) == 1000
