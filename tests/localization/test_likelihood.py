"""Likelihoods and tempering."""

from __future__ import annotations

import math

import torch

from localization.likelihood import LikelihoodParams, inverse_square, temper
from localization.state import Particles, effective_sample_size


def test_tempering_keeps_the_ess_target() -> None:
    log_w = torch.zeros(1000)
    costs = torch.linspace(0, 50, 1000)
    ll = inverse_square(costs, LikelihoodParams(gamma=1.0)) * 20
    beta = temper(log_w, ll, 0.3)
    assert 0 < beta < 1
    assert effective_sample_size(log_w + beta * ll) >= 0.3 * 1000 - 1
    assert temper(log_w, torch.zeros(1000), 0.3) == 1.0
    assert math.isclose(Particles(log_w, log_w, log_w, log_w, log_w).ess(), 1000, rel_tol=1e-6)
