from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from localization.resampling import RESAMPLERS


def _gen(seed: int = 0) -> torch.Generator:
    g = torch.Generator()
    g.manual_seed(seed)
    return g


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
@settings(max_examples=60, deadline=None)
@given(raw=st.lists(st.floats(0.0, 10.0), min_size=1, max_size=60), count=st.integers(1, 200))
def test_indices_valid_and_zero_weight_never_chosen(
    name: str, raw: list[float], count: int
) -> None:
    w = torch.tensor(raw, dtype=torch.float64)
    if float(w.sum()) == 0:
        w = torch.ones_like(w)
    w = w / w.sum()
    index = RESAMPLERS[name](w, count, _gen())
    assert index.shape == (count,) and index.dtype == torch.int64
    assert int(index.min()) >= 0 and int(index.max()) < len(w)
    assert bool((w[index] > 0).all())


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_resampling_is_unbiased(name: str) -> None:
    w = torch.tensor([0.5, 0.25, 0.125, 0.0625, 0.0625], dtype=torch.float64)
    counts = np.zeros(5)
    trials = 2000
    g = _gen(1)
    for _ in range(trials):
        counts += np.bincount(RESAMPLERS[name](w, 7, g).numpy(), minlength=5)
    np.testing.assert_allclose(counts / (trials * 7), w.numpy(), atol=0.01)


def test_systematic_has_low_variance() -> None:
    w = torch.full((10,), 0.1, dtype=torch.float64)
    for seed in range(20):
        counts = np.bincount(RESAMPLERS["systematic"](w, 10, _gen(seed)).numpy(), minlength=10)
        assert (counts == 1).all()  # equal weights: each particle exactly once
