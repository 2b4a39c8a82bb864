"""The motion model: odometry applied in each particle's own frame."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from localization.config import MotionNoise
from localization.motion import Odometry, clamp_yaw, predict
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


def test_a_world_frame_step_moves_every_particle_alike(
    seeded: Callable[..., torch.Generator],
) -> None:
    """GNSS deltas are measured in the world frame: a particle whose heading is off the
    recorded one (a GPS course vs the image top) must not be sent sideways."""
    mpp = 0.5
    noise = MotionNoise(position_m=0.01, relative=0.0, altitude_m=0.01, yaw_deg=0.01)
    # 30 m north-east, read as 30 m forward at a recorded course of 45 deg.
    east, north = 30 / 2**0.5, 30 / 2**0.5
    odo = Odometry(forward_m=30.0, right_m=0.0, dyaw_deg=0.0, east_m=east, north_m=north)
    for yaw in (45.0, 15.0, 80.0):
        moved = predict(_particles(100, yaw), odo, noise, mpp, seeded())
        assert float(moved.col.mean() - 100) * mpp == pytest.approx(east, abs=0.01)
        assert float(100 - moved.row.mean()) * mpp == pytest.approx(north, abs=0.01)
    body = Odometry(forward_m=30.0, right_m=0.0, dyaw_deg=0.0)
    sideways = predict(_particles(100, 15.0), body, noise, mpp, seeded())
    assert float(sideways.col.mean() - 100) * mpp == pytest.approx(30 * 0.2588, abs=0.01)


def test_telemetry_odometry_keeps_the_world_displacement() -> None:
    from localization.odometry import odometry_sequence
    from mafs_tools.dataset import FrameTable
    from mafs_tools.geo import local_offsets_m

    lat, lon = [41.0361, 41.0363, 41.0364], [-83.3065, -83.3062, -83.3060]
    table = FrameTable.build(
        frame=["a.jpg", "b.jpg", "c.jpg"], time_s=[0, 4, 8], lat=lat, lon=lon,
        alt_m=[60, 61, 60], yaw_deg=[63.0, 30.0, 59.0],
    )  # fmt: skip
    sequence, source = odometry_sequence(table)
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=lon[0], lat0=lat[0])
    assert source == "telemetry position deltas" and sequence[0] is None
    for i in (1, 2):
        step = sequence[i]
        assert step is not None
        assert step.east_m == pytest.approx(east[i] - east[i - 1])
        assert step.north_m == pytest.approx(north[i] - north[i - 1])
        assert step.east_north(123.0) == pytest.approx((step.east_m, step.north_m))


def _yaw_offset(yaw: torch.Tensor, centre: float) -> torch.Tensor:
    return torch.remainder(yaw - centre + 180.0, 360.0) - 180.0


@pytest.mark.parametrize("centre", [0.0, 90.0, 355.0])
def test_a_yaw_prior_clamps_yaws_into_its_window_across_north(centre: float) -> None:
    yaws = torch.arange(0.0, 360.0, 0.5)
    z = torch.zeros_like(yaws)
    particles = Particles(z, z, z + 100, yaws, z)
    clamped = clamp_yaw(particles, (centre - 30.0, 60.0))
    offset = _yaw_offset(clamped.yaw, centre)
    assert float(offset.abs().max()) <= 30.0 + 1e-4
    assert float(clamped.yaw.min()) >= 0.0 and float(clamped.yaw.max()) < 360.0
    inside = _yaw_offset(yaws, centre).abs() <= 30.0
    assert torch.allclose(
        _yaw_offset(clamped.yaw[inside], centre), _yaw_offset(yaws[inside], centre), atol=1e-4
    )
    assert torch.equal(clamp_yaw(particles, (centre, 360.0)).yaw, yaws)  # no narrowing
