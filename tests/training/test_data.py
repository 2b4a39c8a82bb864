"""Training samples see images at the scale inference feeds them to the model."""

from __future__ import annotations

import numpy as np
import pytest

from training.data import build_augmentation


def _stripes(width: int, height: int, period: int) -> tuple[np.ndarray, np.ndarray]:
    """A (height, width) image and mask of vertical stripes ``period`` px wide, classes 1/2."""
    mask = (1 + (np.arange(width) // period) % 2).astype(np.uint8)
    mask = np.repeat(mask[None], height, 0)
    image = np.repeat((mask * 100)[..., None], 3, 2).astype(np.uint8)
    return image, mask


def _stripe_widths(mask: np.ndarray) -> list[int]:
    """Widths of the complete runs along the middle row (the first and last may be cut)."""
    row = mask[mask.shape[0] // 2].astype(int)
    edges = np.flatnonzero(np.diff(row)) + 1
    return np.diff(edges).tolist()


@pytest.mark.parametrize("seed", range(4))
def test_frame_training_crops_have_the_inference_scale(seed: int) -> None:
    """A 320 x 180 frame fed at 64 px is 5x smaller; training at scale 1 sees it so too,
    not as crops of its own pixels (the scale the validation and ``mafs segment`` use)."""
    image, mask = _stripes(320, 180, 40)
    val = build_augmentation(64, False, "frame")(image=image, mask=mask)["mask"]
    assert val.shape == (64, 64) and set(_stripe_widths(val)) == {8}
    train = build_augmentation(64, True, "frame", scale=(1.0, 1.0), rotate=0.0)
    train.set_random_seed(seed)
    out = train(image=image, mask=mask)
    assert out["image"].shape == (64, 64, 3)
    assert set(_stripe_widths(out["mask"])) == {8}


def test_tile_training_keeps_the_images_resolution() -> None:
    """A map is segmented in tiles at its own resolution: its training crops keep it."""
    image, mask = _stripes(320, 180, 16)
    for train in (False, True):
        transform = build_augmentation(64, train, "tile", scale=(1.0, 1.0), rotate=0.0)
        transform.set_random_seed(0)
        out = transform(image=image, mask=mask)["mask"]
        assert out.shape == (64, 64) and set(_stripe_widths(out)) == {16}
