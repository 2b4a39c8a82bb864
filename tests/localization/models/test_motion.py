"""The motion model: odometry applied in each particle's own frame."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from localization.models.motion import MotionNoise, Odometry, predict
from localization.state import Particles


def _particles(n: int, yaw: float) -> Particles:
    z = torch.zeros(n)
    return Particles(z + 100, z + 100, z + 200, z + yaw, z)


def test_motion_is_applied_in_each_particle_frame_and_unbiased(
    seeded: Callable[..., torch.Generator],
) -> None:
    mpp = 0.5
    noise = MotionNoise(position_m=3.0, relative=0.0, altitude_m=1.0, yaw_deg=1.0)
    odo = Odometry(forward_m=10.0, right_m=2.0, dyaw_deg=5.0, dalt_m=-3.0)
    east_facing = predict(_particles(20000, 90.0), odo, noise, mpp, seeded())
    # Yaw 90 (east): forward is +col, right is +row (south).
    assert float(east_facing.col.mean() - 100) * mpp == pytest.approx(10.0, abs=0.1)
    assert float(east_facing.row.mean() - 100) * mpp == pytest.approx(2.0, abs=0.1)
    assert float(east_facing.alt.mean()) == pytest.approx(197.0, abs=0.05)
    assert float(east_facing.yaw.mean()) == pytest.approx(95.0, abs=0.05)
    assert float(east_facing.col.std()) * mpp == pytest.approx(3.0, abs=0.1)
    north_facing = predict(_particles(20000, 0.0), odo, noise, mpp, seeded(1))
    assert float(north_facing.row.mean() - 100) * mpp == pytest.approx(-10.0, abs=0.1)
    assert float(north_facing.col.mean() - 100) * mpp == pytest.approx(2.0, abs=0.1)
