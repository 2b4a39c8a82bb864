"""Global search: where on the whole map could the view have been taken?

A particle filter started from uniform particles finds the right place only when some
particle lands in its basin (about 10 m, 10 deg and 20 m of height around the true pose
for SWA): a few thousand particles over a square kilometre, all yaws and a 200 m height
range rarely do, and the filter then spends frames climbing towards it. A cheap version
of the measurement (a few hundred mask points instead of a thousand) scores hundreds of
thousands of uniform poses in the time of a few filter updates, and in that ranking the
poses near the true one come out on top. The filter draws its initial particles, its
exploration and its recovery re-seeding from the best of them (a data-driven proposal,
as in Thrun's Mixture-MCL), and periodically asks whether a far place fits the view
better than the one it holds.

Pure functions of a cost function, a map and a generator; the filter decides when.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from localization import initial
from localization.maps import SemanticMap
from localization.motion import Odometry
from localization.state import CostFunction, Particles

SEARCH_CHUNK = 131_072
"""Candidates scored per batch (bounds the memory of a large search)."""


@dataclass(frozen=True)
class Ranked:
    """Candidate poses, best first, with their costs: ``particles`` (K,) and ``costs`` (K,)
    float32 in the cost function's units (equal weights)."""

    particles: Particles
    costs: torch.Tensor

    def __len__(self) -> int:
        return len(self.particles)

    def take(self, index: torch.Tensor) -> Ranked:
        return Ranked(self.particles.take(index), self.costs[index])


def best_of_uniform(
    candidates: int,
    keep: int,
    cost: CostFunction,
    semantic_map: SemanticMap,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    yaw_range: tuple[float, float] | None = None,
) -> Ranked:
    """The ``keep`` lowest-cost of ``candidates`` poses drawn uniformly over the map, the
    altitude range (m) and all yaws (or ``yaw_range``: (start, width) degrees), best
    first."""
    keep = min(keep, candidates)
    best: Ranked | None = None
    for start in range(0, candidates, SEARCH_CHUNK):
        size = min(SEARCH_CHUNK, candidates - start)
        batch = initial.uniform(size, semantic_map, alt_range, generator, yaw_range=yaw_range)
        ranked = Ranked(batch, cost(batch))
        if best is not None:
            ranked = Ranked(
                Particles.concat([best.particles, ranked.particles]),
                torch.cat([best.costs, ranked.costs]),
            )
        best = ranked.take(_lowest(ranked.costs, keep))
    if best is None:
        raise ValueError("a global search needs at least one candidate")
    return best


@dataclass(frozen=True)
class RefineSteps:
    """Local refinement of candidates: ``rounds`` rounds in which every candidate spawns
    ``spawn`` perturbed copies (Gaussian: ``xy_m`` metres, ``alt_m`` metres, ``yaw_deg``
    degrees, halved each round) and keeps the best of itself and them."""

    rounds: int = 3
    spawn: int = 8
    xy_m: float = 6.0
    alt_m: float = 12.0
    yaw_deg: float = 6.0


def refine(
    ranked: Ranked,
    cost: CostFunction,
    meters_per_pixel: float,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    steps: RefineSteps = RefineSteps(),
) -> Ranked:
    """Each candidate moved downhill by random local search (see :class:`RefineSteps`),
    best first. A candidate far off a basin stays where it is; one inside it moves to the
    bottom, so a coarse candidate becomes comparable with a converged estimate."""
    current = descend(ranked, cost, meters_per_pixel, alt_range, generator, steps)
    return current.take(torch.argsort(current.costs, stable=True))


def descend(
    ranked: Ranked,
    cost: CostFunction,
    meters_per_pixel: float,
    alt_range: tuple[float, float],
    generator: torch.Generator,
    steps: RefineSteps = RefineSteps(),
) -> Ranked:
    """:func:`refine` without the final sort: candidate i of the result descends from
    candidate i of ``ranked`` (the order of a set of tracks is kept)."""
    current = ranked
    count = len(current)
    for round_index in range(steps.rounds if count else 0):
        shrink = 0.5**round_index
        spawned = scatter(
            current.particles,
            steps.spawn,
            (steps.xy_m * shrink, steps.alt_m * shrink, steps.yaw_deg * shrink),
            meters_per_pixel,
            alt_range,
            generator,
        )
        options = torch.cat([current.costs[None], cost(spawned).reshape(steps.spawn, count)])
        choice = torch.argmin(options, dim=0)  # (count,) 0: the candidate itself
        pool = Particles.concat([current.particles, spawned])
        index = choice * count + torch.arange(count, device=pool.device)
        current = Ranked(pool.take(index), options.gather(0, choice[None])[0])
    return current


def scatter(
    base: Particles,
    copies: int,
    sigma: tuple[float, float, float],
    meters_per_pixel: float,
    alt_range: tuple[float, float],
    generator: torch.Generator,
) -> Particles:
    """``copies`` perturbed copies of every particle of ``base``, copy-major ((copies x
    K,): copy j of particle i at ``j * K + i``), equally weighted. ``sigma``: Gaussian
    (horizontal metres, altitude metres, yaw degrees); altitudes stay in ``alt_range``."""
    xy_m, alt_m, yaw_deg = sigma
    n = len(base) * copies

    def normal() -> torch.Tensor:
        return torch.randn(n, generator=generator, device=base.device)

    low, high = alt_range
    return Particles(
        base.col.repeat(copies) + normal() * (xy_m / meters_per_pixel),
        base.row.repeat(copies) + normal() * (xy_m / meters_per_pixel),
        (base.alt.repeat(copies) + normal() * alt_m).clamp(low, high),
        torch.remainder(base.yaw.repeat(copies) + normal() * yaw_deg, 360.0),
        torch.zeros(n, device=base.device),
    )


def _lowest(costs: torch.Tensor, keep: int) -> torch.Tensor:
    """Indices of the ``keep`` lowest costs, ascending (ties in index order)."""
    order = torch.argsort(costs, stable=True)
    return order[:keep]


def retrace(particles: Particles, odometry: Odometry, meters_per_pixel: float) -> Particles:
    """The poses one frame earlier, undoing ``odometry`` exactly (no noise): the inverse
    of :func:`localization.motion.predict` without its noise."""
    yaw = torch.remainder(particles.yaw - odometry.dyaw_deg, 360.0)
    east, north = odometry.east_north(yaw)
    return particles.replace(
        col=particles.col - east / meters_per_pixel,
        row=particles.row + north / meters_per_pixel,
        alt=particles.alt - odometry.dalt_m,
        yaw=yaw,
    )


def sequence_cost(
    frames: Sequence[tuple[CostFunction, Odometry | None]], meters_per_pixel: float
) -> CostFunction:
    """A cost over recent frames: poses of the newest frame are traced back through the
    odometry and each frame's cost is taken where they were; the mean over the frames.

    ``frames``: oldest first, each frame's cost function and the odometry that led into
    it (None: the flight's first frame, where the trace stops). One look-alike view fits
    a wrong place; a wrong place rarely fits the views of several frames in a row."""
    if not frames:
        raise ValueError("a sequence cost needs at least one frame")

    def cost(particles: Particles) -> torch.Tensor:
        total = torch.zeros(len(particles), device=particles.device)
        poses = particles
        used = 0
        for frame_cost, odometry in reversed(frames):
            total += frame_cost(poses)
            used += 1
            if odometry is None:
                break
            poses = retrace(poses, odometry, meters_per_pixel)
        return total / used

    return cost
