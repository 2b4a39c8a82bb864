"""The pose estimate: DBSCAN finds the modes, the heaviest cluster's mean is the estimate.

Never reads ground truth: the cluster chosen is the one with most particle mass (the
reference code picks the cluster nearest the true position). Every cluster found is a
:class:`Mode`; the estimate carries them all, so the filter can tell one fix from a
choice between look-alike places.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from localization.clustering import dbscan_labels
from localization.resampling import systematic
from localization.state import Particles


@dataclass(frozen=True)
class ModeCovariance:
    """How a mode's particles spread about its mean pose (each particle of the clustered,
    weight-resampled subsample counting once): ``north_m2`` and ``east_m2`` and their
    covariance ``north_east_m2`` (m^2), ``alt_m2`` (m^2), and ``yaw_deg2`` (deg^2, of the
    yaws' differences from their circular mean)."""

    north_m2: float
    east_m2: float
    north_east_m2: float
    alt_m2: float
    yaw_deg2: float


@dataclass(frozen=True)
class Mode:
    """One DBSCAN cluster: mean ``col``/``row`` (working px), ``alt`` (m), ``yaw`` (deg),
    ``spread_m`` (RMS horizontal distance of its particles from the mean, metres) and
    ``mass`` (share of the particle mass, 0..1)."""

    col: float
    row: float
    alt: float
    yaw: float
    spread_m: float
    mass: float
    plausible: bool = True
    """Whether the view at the mode's centre fits about as well as at the best mode's
    (judged by the filter; True until then)."""
    covariance: ModeCovariance | None = None
    """How its particles spread about the mean (None: not measured)."""


@dataclass(frozen=True)
class Estimate:
    """The pose estimate: ``mode``, the heaviest cluster (its mean pose on the working
    grid, spread and mass; the whole cloud as one when DBSCAN finds no cluster);
    ``modes``: every cluster, heaviest first; ``converged``: one tight mode holds most of
    the mass and no rival holds ``rival_share`` or more (the filter also asks this to
    last, see :class:`localization.convergence.Convergence`)."""

    mode: Mode
    converged: bool
    modes: tuple[Mode, ...] = ()
    rival_share: float = 0.05

    @property
    def mode_count(self) -> int:
        """Clusters holding at least the rival share of the mass."""
        return sum(m.mass >= self.rival_share for m in self.modes)

    @property
    def top_two_ratio(self) -> float:
        """Mass of the second mode over the mass of the first (0: a single mode)."""
        return mode_ratio(self.modes)


def circular_mean_deg(angles: np.ndarray) -> float:
    rad = np.radians(angles)
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)


def mode_covariance(
    xy_m: NDArray[np.float64], alt_m: NDArray[np.float64], yaw_deg: NDArray[np.float64]
) -> ModeCovariance:
    """The :class:`ModeCovariance` of one mode's points: ``xy_m`` (K, 2) metres along the
    working grid's columns (east) and rows (south: rows go down), ``alt_m`` and
    ``yaw_deg`` (K,)."""
    east, south = (xy_m - xy_m.mean(axis=0)).T
    alt = alt_m - alt_m.mean()
    turn = (yaw_deg - circular_mean_deg(yaw_deg) + 180.0) % 360.0 - 180.0
    return ModeCovariance(
        north_m2=float(np.mean(south * south)),
        east_m2=float(np.mean(east * east)),
        north_east_m2=-float(np.mean(south * east)),
        alt_m2=float(np.mean(alt * alt)),
        yaw_deg2=float(np.mean(turn * turn)),
    )


def cluster_modes(
    xy_m: NDArray[np.float64],
    alt_m: NDArray[np.float64],
    yaw_deg: NDArray[np.float64],
    labels: NDArray[np.int64],
    meters_per_pixel: float,
) -> list[Mode]:
    """Every cluster of equally weighted sample points as a :class:`Mode`, heaviest first.

    ``xy_m``: (K, 2) metres; ``alt_m``, ``yaw_deg``: (K,); ``labels``: (K,) DBSCAN labels
    (-1: noise, which belongs to no mode but counts in the total mass).
    """
    count = len(labels)
    modes: list[Mode] = []
    for label in np.unique(labels[labels >= 0]):
        members = labels == label
        centre = xy_m[members].mean(axis=0)
        spread = math.sqrt(float(np.mean(np.sum((xy_m[members] - centre) ** 2, axis=1))))
        modes.append(
            Mode(
                col=float(centre[0] / meters_per_pixel),
                row=float(centre[1] / meters_per_pixel),
                alt=float(alt_m[members].mean()),
                yaw=circular_mean_deg(yaw_deg[members]),
                spread_m=spread,
                mass=float(members.sum()) / count,
                covariance=mode_covariance(xy_m[members], alt_m[members], yaw_deg[members]),
            )
        )
    modes.sort(key=lambda m: -m.mass)
    return modes


def mode_ratio(modes: tuple[Mode, ...] | list[Mode]) -> float:
    """Mass of the second-heaviest mode over the heaviest (0 with fewer than two)."""
    if len(modes) < 2 or modes[0].mass <= 0:
        return 0.0
    return modes[1].mass / modes[0].mass


def place_distance_m(a: Mode, b: Mode, meters_per_pixel: float) -> float:
    """Horizontal distance between two mode centres, metres (altitude ignored)."""
    return math.hypot(a.col - b.col, a.row - b.row) * meters_per_pixel


def single_mode(
    modes: tuple[Mode, ...] | list[Mode],
    converge_m: float = 15.0,
    converge_mass: float = 0.5,
    rival_share: float = 0.05,
    meters_per_pixel: float | None = None,
    place_m: float = 12.0,
) -> bool:
    """One fix: the heaviest mode is tight (``spread_m < converge_m``), its place holds at
    least ``converge_mass`` of the mass, and no other place holds ``rival_share`` or more.

    With ``meters_per_pixel`` given, modes whose centre lies within ``place_m``
    horizontally of the heaviest one are the same place (the same spot at another
    altitude, which DBSCAN splits in (x, y, altitude)): their mass counts for it, not
    as a rival. Without it every other mode is another place."""
    if not modes:
        return False
    best = modes[0]

    def same_place(m: Mode) -> bool:
        return (
            meters_per_pixel is not None and place_distance_m(m, best, meters_per_pixel) <= place_m
        )

    others = modes[1:]
    mass = best.mass + sum(m.mass for m in others if same_place(m))
    rivals = [m for m in others if m.mass >= rival_share and not same_place(m)]
    return best.spread_m < converge_m and mass >= converge_mass and not rivals


def estimate(
    particles: Particles,
    meters_per_pixel: float,
    generator: torch.Generator,
    eps_m: float = 12.0,
    min_share: float = 0.01,
    max_points: int = 2000,
    converge_m: float = 15.0,
    converge_mass: float = 0.5,
    rival_share: float = 0.05,
) -> Estimate:
    """Cluster a weight-resampled subsample of the particles in (x, y, altitude) metres.

    Clusters are DBSCAN's (``eps_m`` radius, at least ``min_share`` of the subsample per
    core point), so two modes are always more than ``eps_m`` apart.
    """
    count = min(len(particles), max_points)
    index = systematic(particles.normalised_weights(), count, generator)
    sample = particles.resample(index)
    xy = (
        torch.stack([sample.col, sample.row], dim=1).cpu().numpy().astype(np.float64)
        * meters_per_pixel
    )
    alt = sample.alt.cpu().numpy().astype(np.float64)
    yaw = sample.yaw.cpu().numpy().astype(np.float64)
    features = np.column_stack([xy, alt])
    labels = dbscan_labels(features, eps_m, max(5, int(min_share * count)))
    modes = cluster_modes(xy, alt, yaw, labels, meters_per_pixel)
    if modes:
        best = modes[0]
    else:
        centre = xy.mean(axis=0)
        spread = math.sqrt(float(np.mean(np.sum((xy - centre) ** 2, axis=1))))
        best = Mode(
            col=float(centre[0] / meters_per_pixel),
            row=float(centre[1] / meters_per_pixel),
            alt=float(alt.mean()),
            yaw=circular_mean_deg(yaw),
            spread_m=spread,
            mass=1.0,
            covariance=mode_covariance(xy, alt, yaw),
        )
    return Estimate(
        best,
        converged=single_mode(
            modes, converge_m, converge_mass, rival_share, meters_per_pixel, eps_m
        ),
        modes=tuple(modes),
        rival_share=rival_share,
    )
