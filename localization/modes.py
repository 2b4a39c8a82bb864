"""The cloud mode by mode: which particles belong to which mode, the mass floor that keeps
a look-alike place alive while the views cannot rule it out, and resampling per mode.

Pure functions of the particles and the :class:`~localization.estimate.Mode` list that
:func:`localization.estimate.estimate` found; the filter decides when they run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import torch

from localization.adaptive import mode_budget
from localization.config import ModeConfig
from localization.consistency import plausible
from localization.estimate import Estimate, Mode, single_mode
from localization.resampling import Resampler
from localization.state import Particles


def assign_modes(
    particles: Particles, modes: tuple[Mode, ...], meters_per_pixel: float, radius_m: float
) -> torch.Tensor:
    """(N,) int64 index of the mode each particle belongs to: the nearest mode centre in
    (x, y, altitude) metres, when within ``radius_m`` or three times the mode's spread;
    ``len(modes)`` for particles near none (the background)."""
    col = torch.tensor([m.col for m in modes], device=particles.device)
    row = torch.tensor([m.row for m in modes], device=particles.device)
    alt = torch.tensor([m.alt for m in modes], device=particles.device)
    reach = torch.tensor([max(radius_m, 3 * m.spread_m) for m in modes], device=particles.device)
    d2 = (
        ((particles.col[:, None] - col[None]) * meters_per_pixel) ** 2
        + ((particles.row[:, None] - row[None]) * meters_per_pixel) ** 2
        + (particles.alt[:, None] - alt[None]) ** 2
    )
    nearest = torch.argmin(d2, dim=1)
    inside = d2.gather(1, nearest[:, None]).reshape(-1) <= reach[nearest] ** 2
    return torch.where(inside, nearest, torch.full_like(nearest, len(modes)))


def mode_reach_m(settings: ModeConfig) -> float:
    """How far from a mode's centre a particle still belongs to it (at least), metres."""
    return 3 * settings.eps_m


def pose_particles(poses: Sequence[Mode], device: torch.device) -> Particles:
    """One particle at each pose, equally weighted (to ask a cost function about them)."""

    def column(values: list[float]) -> torch.Tensor:
        return torch.tensor(values, dtype=torch.float32, device=device)

    return Particles(
        column([p.col for p in poses]),
        column([p.row for p in poses]),
        column([p.alt for p in poses]),
        column([p.yaw for p in poses]),
        column([0.0] * len(poses)),
    )


def keep_rivals(
    particles: Particles,
    log_w: torch.Tensor,
    current: Estimate,
    costs: list[float],
    settings: ModeConfig,
    cost_floor: float,
    meters_per_pixel: float,
) -> tuple[torch.Tensor, Estimate, list[float]]:
    """Lift every mode that still explains the view (``costs``: the cost at each mode's
    centre, see :func:`localization.consistency.plausible`) to at least
    ``settings.floor_share`` of the mass. ``log_w``: (N,) unnormalised log weights of
    ``particles``. Returns the new log weights, the estimate with the new masses
    (heaviest first) and the cost at each mode's centre in that order."""
    modes = current.modes
    alive = plausible(costs, settings.rival_cost_ratio, cost_floor)
    groups = assign_modes(particles, modes, meters_per_pixel, mode_reach_m(settings))
    weights = torch.softmax(log_w.double(), dim=0)
    log_w = log_w.clone()
    for k, keep in enumerate(alive):
        mass = float(weights[groups == k].sum())
        if keep and 0 < mass < settings.floor_share:
            log_w[groups == k] += math.log(settings.floor_share / mass)
    weights = torch.softmax(log_w.double(), dim=0)
    masses = [float(weights[groups == k].sum()) for k in range(len(modes))]
    order = sorted(range(len(modes)), key=lambda k: -masses[k])
    lifted = tuple(replace(modes[k], mass=masses[k], plausible=alive[k]) for k in order)
    converged = single_mode(
        lifted,
        settings.converge_m,
        rival_share=settings.rival_share,
        meters_per_pixel=meters_per_pixel,
        place_m=settings.eps_m,
    )
    updated = Estimate(
        lifted[0], converged=converged, modes=lifted, rival_share=current.rival_share
    )
    return log_w, updated, [costs[k] for k in order]


def resample(
    particles: Particles,
    modes: tuple[Mode, ...],
    count: int,
    resampler: Resampler,
    settings: ModeConfig,
    meters_per_pixel: float,
    generator: torch.Generator,
    jitter: Callable[[Particles], Particles],
) -> Particles:
    """``count`` particles drawn by ``resampler`` and ``jitter``-ed (roughened): from the
    whole cloud, equally weighted, with fewer than two ``modes``; else mode by mode (and
    from the background of particles near no mode), each group at least
    ``settings.floor_share`` of them while it is plausible
    (:func:`localization.adaptive.mode_budget`), jittered apart and weighted with its
    mass: a weak mode keeps enough particles to win later."""
    if len(modes) < 2:
        return jitter(
            particles.resample(resampler(particles.normalised_weights(), count, generator))
        )
    groups = assign_modes(particles, modes, meters_per_pixel, mode_reach_m(settings))
    weights = particles.normalised_weights()
    masses = [float(weights[groups == g].sum()) for g in range(len(modes) + 1)]
    background = round(masses[-1] * count)
    budget = [
        *mode_budget(
            masses[:-1], count - background, settings.floor_share, [m.plausible for m in modes]
        ),
        background,
    ]
    parts: list[Particles] = []
    for g, n in enumerate(budget):
        members = torch.nonzero(groups == g).reshape(-1)
        if n == 0 or len(members) == 0 or masses[g] <= 0:
            continue
        local = weights[members] / masses[g]
        index = members[resampler(local, n, generator)]
        part = jitter(particles.resample(index))
        parts.append(part.replace(log_w=torch.full_like(part.log_w, math.log(masses[g] / n))))
    return Particles.concat(parts)
