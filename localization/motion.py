"""Prediction: odometry applied in each particle's own frame (or, measured in the world
frame, as it is), plus Gaussian noise.

The noise is zero-mean (the reference code adds N(2, 15), a bias of 2 px per step).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from localization.config import MotionNoise
from localization.state import Particles
from mafs_tools.geo import Planar, body_to_east_north


@dataclass(frozen=True)
class Odometry:
    """Motion since the previous frame: displacement in the body frame of the previous
    frame (metres; forward = top edge of the image), yaw change (deg), height change (m).

    ``east_m``/``north_m``: the displacement in the world frame, when that is where it was
    measured (GNSS position deltas). It is then applied as it is, whatever a particle's
    heading: rotating it into the body frame with the recorded heading and back with the
    particle's would add the recorded heading's error (a GPS course is off the image top
    by the crab angle, 10-30 deg on a fixed wing) to every step. ``forward_m``/``right_m``
    are then its reading at the recorded heading."""

    forward_m: float = 0.0
    right_m: float = 0.0
    dyaw_deg: float = 0.0
    dalt_m: float = 0.0
    east_m: float | None = None
    north_m: float | None = None

    @property
    def step_m(self) -> float:
        """Length of the displacement, metres."""
        return float((self.forward_m**2 + self.right_m**2) ** 0.5)

    def east_north(self, yaw_deg: Planar) -> tuple[Planar, Planar]:
        """(east, north) metres of the displacement for a body heading ``yaw_deg`` (deg
        clockwise from north; a float or an (N,) tensor, and the result likewise)."""
        if self.east_m is None or self.north_m is None:
            if isinstance(yaw_deg, torch.Tensor):
                forward = torch.full_like(yaw_deg, self.forward_m)
                return body_to_east_north(forward, torch.full_like(yaw_deg, self.right_m), yaw_deg)
            return body_to_east_north(self.forward_m, self.right_m, yaw_deg)  # type: ignore[arg-type]
        if isinstance(yaw_deg, torch.Tensor):
            return torch.full_like(yaw_deg, self.east_m), torch.full_like(yaw_deg, self.north_m)
        return self.east_m, self.north_m  # type: ignore[return-value]


def predict(
    particles: Particles,
    odometry: Odometry,
    noise: MotionNoise,
    meters_per_pixel: float,
    generator: torch.Generator,
) -> Particles:
    """Move every particle by ``odometry`` in its own yaw frame, then add noise."""
    n = len(particles)
    device = particles.device
    east, north = odometry.east_north(particles.yaw)
    step = odometry.step_m
    sigma_px = (noise.position_m + noise.relative * step) / meters_per_pixel

    def normal() -> torch.Tensor:
        return torch.randn(n, generator=generator, device=device, dtype=particles.col.dtype)

    col = particles.col + east / meters_per_pixel + normal() * sigma_px
    row = particles.row - north / meters_per_pixel + normal() * sigma_px
    alt = (particles.alt + odometry.dalt_m + normal() * noise.altitude_m).clamp_(
        min=noise.min_alt_m
    )
    new_yaw = torch.remainder(particles.yaw + odometry.dyaw_deg + normal() * noise.yaw_deg, 360.0)
    return particles.replace(col=col, row=row, alt=alt, yaw=new_yaw)


@dataclass(frozen=True)
class Climb:
    """The height change the odometry has measured since the first frame: ``metres``
    over ``steps`` frames."""

    metres: float = 0.0
    steps: int = 0

    def after(self, odometry: Odometry) -> Climb:
        """The climb one frame later."""
        return Climb(self.metres + odometry.dalt_m, self.steps + 1)


def altitude_window(base: tuple[float, float], climb: Climb, noise_m: float) -> tuple[float, float]:
    """Where the UAV can be now, metres above ground, given that it started within ``base``
    and the odometry has measured ``climb``, each frame's height change with ``noise_m``
    of 1-sigma error: ``base`` shifted by the climb and widened by three sigma of the
    accumulated error."""
    slack = 3.0 * noise_m * climb.steps**0.5
    low, high = base
    return max(1.0, low + climb.metres - slack), max(1.0, high + climb.metres + slack)


def clamp_yaw(particles: Particles, yaw_range: tuple[float, float]) -> Particles:
    """Particles with their yaw clamped into ``yaw_range`` ((start, width) degrees,
    clockwise; a width of 360 or more leaves every yaw as it is)."""
    start, width = yaw_range
    if width >= 360.0:
        return particles
    centre = start + width / 2
    offset = torch.remainder(particles.yaw - centre + 180.0, 360.0) - 180.0
    yaw = torch.remainder(centre + offset.clamp(-width / 2, width / 2), 360.0)
    return particles.replace(yaw=yaw)


def clamp_altitude(particles: Particles, window: tuple[float, float]) -> Particles:
    """Particles with their altitude clamped into ``window`` (metres)."""
    low, high = window
    return particles.replace(alt=particles.alt.clamp(low, high))
