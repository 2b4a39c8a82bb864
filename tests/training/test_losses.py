"""The segmentation losses: Lovasz-softmax against its definition, the loss kinds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mafs_tools.classes import IGNORE_INDEX
from mafs_tools.errors import ConfigError
from training.config import TrainConfig
from training.losses import lovasz_softmax_loss, segmentation_loss


def _reference_lovasz(probs: np.ndarray, labels: np.ndarray) -> float:
    """Berman et al.'s algorithm, one class at a time: probs (P, C), labels (P,)."""
    losses = []
    for c in range(probs.shape[1]):
        fg = (labels == c).astype(np.float64)
        if fg.sum() == 0:
            continue
        errors = np.abs(fg - probs[:, c])
        order = np.argsort(-errors, kind="stable")
        fg_sorted = fg[order]
        gts = fg_sorted.sum()
        jaccard = 1 - (gts - np.cumsum(fg_sorted)) / (gts + np.cumsum(1 - fg_sorted))
        jaccard[1:] = jaccard[1:] - jaccard[:-1]
        losses.append(float(errors[order] @ jaccard))
    return float(np.mean(losses))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), classes=st.integers(2, 6))
def test_lovasz_equals_the_reference_algorithm(seed: int, classes: int) -> None:
    generator = torch.Generator().manual_seed(seed)
    logits = torch.randn(2, classes, 5, 6, generator=generator, dtype=torch.float64)
    target = torch.randint(0, classes, (2, 5, 6), generator=generator)
    target[0, 0, :3] = IGNORE_INDEX
    valid = (target != IGNORE_INDEX).reshape(-1).numpy()
    probs = torch.softmax(logits, 1).permute(0, 2, 3, 1).reshape(-1, classes).numpy()[valid]
    expected = _reference_lovasz(probs, target.reshape(-1).numpy()[valid])
    assert float(lovasz_softmax_loss(logits, target)) == pytest.approx(expected, abs=1e-9)


def test_lovasz_of_a_hard_prediction_is_one_minus_the_mean_iou() -> None:
    """For one-hot predictions the Lovasz extension is the Jaccard loss itself."""
    generator = np.random.default_rng(3)
    target = generator.integers(0, 4, (1, 8, 8))
    predicted = np.where(generator.random((1, 8, 8)) < 0.3, (target + 1) % 4, target)
    logits = torch.from_numpy(np.eye(4)[predicted].transpose(0, 3, 1, 2) * 60.0)
    ious = [
        np.sum((predicted == c) & (target == c)) / np.sum((predicted == c) | (target == c))
        for c in range(4)
        if np.any(target == c)
    ]
    loss = float(lovasz_softmax_loss(logits.double(), torch.from_numpy(target)))
    assert loss == pytest.approx(1 - np.mean(ious), abs=1e-6)
    assert 0.2 < loss < 0.8


def test_lovasz_falls_as_the_prediction_improves_and_has_a_gradient() -> None:
    target = torch.zeros(1, 4, 4, dtype=torch.long)
    target[0, :, 2:] = 1
    right = torch.stack([(target == 0).double(), (target == 1).double()], 1) * 4
    logits = (right * 0.25).requires_grad_()
    loss = lovasz_softmax_loss(logits, target)
    loss.backward()
    assert logits.grad is not None and float(logits.grad.abs().sum()) > 0
    assert float(lovasz_softmax_loss(right, target)) < loss.item()


def test_ce_plus_lovasz_sums_its_terms_and_an_unlabelled_batch_is_zero() -> None:
    generator = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, 4, 4, generator=generator)
    target = torch.randint(0, 3, (2, 4, 4), generator=generator)
    total = segmentation_loss(logits, target, "ce+lovasz")
    parts = segmentation_loss(logits, target, "ce") + lovasz_softmax_loss(logits, target)
    assert float(total) == pytest.approx(float(parts))
    blank = torch.full_like(target, IGNORE_INDEX)
    assert float(segmentation_loss(logits, blank, "ce+lovasz")) == 0.0
    assert float(lovasz_softmax_loss(logits, blank)) == 0.0  # not NaN


@pytest.mark.parametrize("kind", ["ce+iou", "ce+ce", "", "dice+"])
def test_an_unknown_or_repeated_loss_term_is_refused(kind: str) -> None:
    with pytest.raises(ConfigError, match="loss must join distinct terms"):
        TrainConfig(loss=kind)
