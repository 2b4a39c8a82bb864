"""Coarse-to-fine weighing: the full measurement only where it can still matter.

Every particle is scored by the measurement's cheap ``coarse`` cost (SWA:
``localize.coarse_samples`` mask points read from a 4x coarser level of the distance
fields, :class:`~localization.measurement.swa.FieldLevel`); the ``keep`` share of them with the highest coarse
posterior (prior log weight + coarse log-likelihood) is scored again by the ``fine``
cost (all ``samples`` points), and those costs are the ones the filter weighs. The
others, whose coarse cost already puts them below every kept particle, get their coarse
cost shifted by the kept set's median ``fine - coarse`` difference: a cost monotone in
the coarse one (so their weights keep the coarse ranking), on the fine cost's scale
(so they are not lifted above kept particles by the selection's bias: the kept set is
chosen for low coarse costs, its fine costs are higher on average).

With ``keep`` 1, no coarse cost, or no more particles than the least kept count, the
filter scores every particle on the fine cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from localization.state import CostFunction, Particles


@dataclass(frozen=True)
class CoarseToFine:
    """One coarse-to-fine scoring of N particles: ``costs`` (N,) float32, fine where
    kept, derived elsewhere; ``kept`` (M,) int64 indices of the particles scored on the
    fine cost, ascending; ``coarse`` (N,) float32 every particle's coarse cost;
    ``shift``: the cost added to a coarse cost to derive a dropped particle's."""

    costs: torch.Tensor
    kept: torch.Tensor
    coarse: torch.Tensor
    shift: float


def kept_count(total: int, keep: float, least: int = 1) -> int:
    """Particles of ``total`` scored on the fine cost at a ``keep`` share, rounded up:
    at least ``least`` (>= 1), at most ``total``."""
    return min(total, max(least, math.ceil(keep * total)))


def coarse_to_fine(
    particles: Particles,
    fine: CostFunction,
    coarse: CostFunction,
    posterior: Callable[[torch.Tensor], torch.Tensor],
    keep: float,
    least: int = 1,
) -> CoarseToFine:
    """Score ``particles`` (N) coarse to fine (see the module's docstring).

    ``posterior``: (N,) coarse costs -> (N,) log weights the particles would get under
    them (the ranking of the kept set; ties go to the lower index); ``keep`` in (0, 1]:
    the share of particles scored on ``fine``, at least ``least`` of them."""
    coarse_costs = coarse(particles)
    count = kept_count(len(particles), keep, least)
    order = torch.argsort(posterior(coarse_costs), descending=True, stable=True)
    kept = torch.sort(order[:count]).values
    fine_kept = fine(particles.take(kept))
    if count == len(particles):
        return CoarseToFine(fine_kept, kept, coarse_costs, 0.0)
    shift = float(torch.median(fine_kept - coarse_costs[kept])) if count else 0.0
    costs = (coarse_costs + shift).clamp_(min=0.0)
    costs[kept] = fine_kept
    return CoarseToFine(costs, kept, coarse_costs, shift)
