"""Resampling schemes. One signature: ``(weights (N,), count, generator) -> (count,) int64``.

``weights`` must be non-negative and sum to 1 (within float precision).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from localization.names import ResamplerName

Resampler = Callable[[torch.Tensor, int, torch.Generator], torch.Tensor]


def _search(weights: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    cumulative = torch.cumsum(weights.double(), dim=0)
    cumulative = cumulative / cumulative[-1]
    index = torch.searchsorted(cumulative, positions.double(), right=True)
    return index.clamp_(max=weights.shape[0] - 1)


def systematic(weights: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """One uniform offset, ``count`` evenly spaced positions: lowest variance, O(N)."""
    u = torch.rand(1, generator=generator, device=weights.device, dtype=torch.float64)
    positions = (torch.arange(count, device=weights.device, dtype=torch.float64) + u) / count
    return _search(weights, positions)


def stratified(weights: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """One uniform draw inside each of ``count`` equal strata."""
    u = torch.rand(count, generator=generator, device=weights.device, dtype=torch.float64)
    positions = (torch.arange(count, device=weights.device, dtype=torch.float64) + u) / count
    return _search(weights, positions)


def multinomial(weights: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """Independent draws (the textbook scheme, highest variance)."""
    u = torch.rand(count, generator=generator, device=weights.device, dtype=torch.float64)
    return _search(weights, torch.sort(u).values)


def residual(weights: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """floor(count * w) copies of each particle, the remainder drawn systematically."""
    expected = weights.double() * count
    copies = torch.floor(expected).to(torch.int64)
    fixed = torch.repeat_interleave(torch.arange(weights.shape[0], device=weights.device), copies)
    remaining = count - int(copies.sum())
    if remaining <= 0:
        return fixed[:count]
    rest = expected - copies
    return torch.cat([fixed, systematic(rest / rest.sum(), remaining, generator)])


RESAMPLERS: dict[ResamplerName, Resampler] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}
