"""The pose estimate: DBSCAN drops outliers, the heaviest cluster's mean is the estimate.

Never reads ground truth: the cluster chosen is the one with most particle mass (the
reference code picks the cluster nearest the true position).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from localization.resampling import systematic
from localization.state import Particles


@dataclass(frozen=True)
class Estimate:
    """Pose estimate on the working grid: ``col``/``row`` px, ``alt`` m, ``yaw`` deg;
    ``spread_m``: RMS horizontal distance of the cluster's particles from its mean;
    ``mass``: share of the particle mass in the cluster."""

    col: float
    row: float
    alt: float
    yaw: float
    spread_m: float
    mass: float
    converged: bool


def circular_mean_deg(angles: np.ndarray) -> float:
    rad = np.radians(angles)
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)


def estimate(
    particles: Particles,
    meters_per_pixel: float,
    generator: torch.Generator,
    eps_m: float = 12.0,
    min_share: float = 0.01,
    max_points: int = 2000,
    converge_m: float = 15.0,
    converge_mass: float = 0.5,
) -> Estimate:
    """Cluster a weight-resampled subsample of the particles in (x, y, altitude) metres."""
    from sklearn.cluster import DBSCAN

    count = min(len(particles), max_points)
    index = systematic(particles.normalised_weights(), count, generator)
    sample = particles.take(index)
    xy = (
        torch.stack([sample.col, sample.row], dim=1).cpu().numpy().astype(np.float64)
        * meters_per_pixel
    )
    alt = sample.alt.cpu().numpy().astype(np.float64)
    yaw = sample.yaw.cpu().numpy().astype(np.float64)
    features = np.column_stack([xy, alt])
    labels = DBSCAN(eps=eps_m, min_samples=max(5, int(min_share * count))).fit_predict(features)
    clustered = labels >= 0
    if clustered.any():
        best = np.bincount(labels[clustered]).argmax()
        members = labels == best
    else:
        members = np.ones(count, dtype=bool)
    centre = xy[members].mean(axis=0)
    spread = math.sqrt(float(np.mean(np.sum((xy[members] - centre) ** 2, axis=1))))
    mass = float(members.mean())
    return Estimate(
        col=float(centre[0] / meters_per_pixel),
        row=float(centre[1] / meters_per_pixel),
        alt=float(alt[members].mean()),
        yaw=circular_mean_deg(yaw[members]),
        spread_m=spread,
        mass=mass,
        converged=spread < converge_m and mass >= converge_mass,
    )
