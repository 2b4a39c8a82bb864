"""Costs -> log-likelihoods, and likelihood tempering.

* ``inverse_square``: the paper's weight ``(1 / (cost + gamma))^2``; ``gamma`` slows
  convergence.
* ``exponential``: ``exp(-cost / scale)``.

Tempering raises the likelihood to a power ``beta`` in (0, 1] chosen so the effective
sample size after the update stays above a target share of the particles: early, when
the cloud is spread over the whole map, it stops one lucky frame from wiping out the
right hypotheses; once the cloud has converged ``beta`` is 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from localization.names import LikelihoodName
from localization.state import effective_sample_size


@dataclass(frozen=True)
class LikelihoodParams:
    """The parameters of every likelihood; each one reads those it needs by name."""

    gamma: float = 1.0
    """``inverse_square``: cost offset, same unit as the costs."""
    scale: float = 1.0
    """``exponential``: cost per e-fold."""


def inverse_square(costs: torch.Tensor, params: LikelihoodParams) -> torch.Tensor:
    """(N,) log-likelihood of the paper's inverse-square weight ``(1 / (cost + gamma))^2``."""
    return -2.0 * torch.log(costs + params.gamma)


def exponential(costs: torch.Tensor, params: LikelihoodParams) -> torch.Tensor:
    """(N,) log-likelihood ``-cost / scale``."""
    return -costs / params.scale


Likelihood = Callable[[torch.Tensor, LikelihoodParams], torch.Tensor]
"""(N,) costs and the parameters -> (N,) log-likelihoods."""

LIKELIHOODS: dict[LikelihoodName, Likelihood] = {
    "inverse_square": inverse_square,
    "exponential": exponential,
}


def temper(log_w: torch.Tensor, log_lik: torch.Tensor, ess_share: float) -> float:
    """The largest ``beta`` in (0, 1] keeping ESS(log_w + beta * log_lik) >= share * N."""
    n = log_w.shape[0]
    target = ess_share * n
    if ess_share <= 0 or effective_sample_size(log_w + log_lik) >= target:
        return 1.0
    low, high = 0.0, 1.0
    for _ in range(30):
        mid = (low + high) / 2
        if effective_sample_size(log_w + mid * log_lik) >= target:
            low = mid
        else:
            high = mid
    return max(low, 1e-6)
