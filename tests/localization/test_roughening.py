"""Roughening: jitter in proportion to the cloud's spread, with floors and the altitude cap."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from localization.config import RougheningConfig
from localization.roughening import circular_std_deg, roughen
from localization.state import Particles


def _cloud(n: int, spread: float, generator: torch.Generator) -> Particles:
    def normal(scale: float, mean: float) -> torch.Tensor:
        return mean + scale * torch.randn(n, generator=generator)

    return Particles(
        normal(spread, 500.0),
        normal(spread, 500.0),
        normal(spread, 200.0),
        torch.remainder(normal(spread, 0.0), 360.0),
        normal(1.0, 0.0),
    )


def test_circular_std_spans_north() -> None:
    assert circular_std_deg(torch.tensor([359.0, 1.0, 359.0, 1.0])) == pytest.approx(1.0, rel=1e-3)


def test_jitter_follows_the_spread_keeps_the_weights_and_caps_the_altitude(
    seeded: Callable[..., torch.Generator],
) -> None:
    n, spread = 10_000, 8.0
    cloud = _cloud(n, spread, seeded(0))
    settings = RougheningConfig(constant=0.5, min_m=0.0, min_alt_m=0.0, min_yaw_deg=0.0)
    moved = roughen(cloud, settings, meters_per_pixel=1.0, generator=seeded(1))
    expected = 0.5 * n ** (-1 / 4) * spread  # K * spread * N^(-1/4)
    assert float(torch.std(moved.col - cloud.col)) == pytest.approx(expected, rel=0.05)
    assert float(torch.std(moved.alt - cloud.alt)) == pytest.approx(expected, rel=0.05)
    assert torch.equal(moved.log_w, cloud.log_w)
    capped = roughen(cloud, settings, meters_per_pixel=1.0, generator=seeded(1), max_alt_m=0.1)
    assert float(torch.std(capped.alt - cloud.alt)) == pytest.approx(0.1, rel=0.05)


def test_a_collapsed_cloud_still_gets_the_floors(seeded: Callable[..., torch.Generator]) -> None:
    cloud = _cloud(5000, 0.0, seeded(0))
    settings = RougheningConfig(min_m=2.0, min_alt_m=3.0, min_yaw_deg=0.5)
    moved = roughen(cloud, settings, meters_per_pixel=0.5, generator=seeded(2))
    assert float(torch.std(moved.row - cloud.row)) == pytest.approx(4.0, rel=0.05)  # 2 m in px
    assert float(torch.std(moved.alt - cloud.alt)) == pytest.approx(3.0, rel=0.05)
    one = _cloud(1, 0.0, seeded(0))
    assert roughen(one, settings, 0.5, seeded(2)) is one  # nothing to measure a spread of
