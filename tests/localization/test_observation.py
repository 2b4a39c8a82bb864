"""Mask points: a soft mask (class probabilities) scores the expected distance under the
segmenter's posterior; a one-hot soft mask is exactly its hard mask."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from localization.maps import SemanticMap, class_channel_lut
from localization.measurement.swa import swa_costs
from localization.observation import (
    SOFT_MIN_SHARE,
    observation_from_mask,
    soft_channels,
)
from localization.state import Particles
from mafs_tools.camera import Camera
from mafs_tools.classes import SemanticClass
from mafs_tools.masks import SoftMask

CAMERA = Camera(model="test", width=96, height=64, hfov_deg=80.0)
EQUAL = dict.fromkeys(SemanticClass, 1.0)
"""Every class weight 1, so the expectation is not re-weighted by alpha."""


def _onehot(ids: np.ndarray, classes: int = 7) -> np.ndarray:
    return (ids[None] == np.arange(classes)[:, None, None]).astype(np.float32)


def _random_ids(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 7, size=(8, 12)).astype(np.uint8)  # mafs-uav ids 0..6
    return np.kron(blocks, np.ones((8, 8), dtype=np.uint8))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_one_hot_soft_mask_gives_the_hard_masks_points(seed: int) -> None:
    ids = _random_ids(seed)
    hard = observation_from_mask(ids, CAMERA, samples=300)
    soft = observation_from_mask(SoftMask(ids, _onehot(ids)), CAMERA, samples=300)
    for name in ("right", "forward", "channel", "weight"):
        assert torch.equal(getattr(hard, name), getattr(soft, name)), name
    assert soft.coverage == hard.coverage


def test_probabilities_at_a_coarser_resolution_are_read_where_the_points_are() -> None:
    ids = _random_ids(3)
    coarse = _onehot(ids[::8, ::8])  # the model's output: one cell per 8 x 8 block
    hard = observation_from_mask(ids, CAMERA, samples=200)
    soft = observation_from_mask(SoftMask(ids, coarse), CAMERA, samples=200)
    assert torch.equal(hard.channel, soft.channel) and torch.equal(hard.weight, soft.weight)


def _tiny_map() -> SemanticMap:
    from mafs_tools.geo import Bounds, MapGeoref

    rng = np.random.default_rng(5)
    blocks = rng.integers(0, 5, size=(30, 40)).astype(np.uint8)
    labels = np.kron(blocks, np.ones((6, 6), dtype=np.uint8))
    georef = MapGeoref(240, 180, Bounds(24.94, 60.17, 24.944, 60.1716))
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=20)


def _particles(n: int, smap: SemanticMap) -> Particles:
    rng = np.random.default_rng(9)
    g = smap.georef

    def t(values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(values, dtype=torch.float32)

    return Particles(
        t(rng.uniform(0, g.width, n)),
        t(rng.uniform(0, g.height, n)),
        t(rng.uniform(40, 90, n)),
        t(rng.uniform(0, 360, n)),
        t(np.zeros(n)),
    )


@pytest.mark.parametrize("share", [0.5, 0.3])
def test_the_cost_of_a_soft_mask_is_the_expected_cost_under_its_probabilities(
    share: float,
) -> None:
    """Every pixel split between ground and road (``share`` road): the cost of every
    particle is (1 - share) x the all-ground cost + share x the all-road cost."""
    smap = _tiny_map()
    particles = _particles(500, smap)
    ground = np.full((64, 96), SemanticClass.GROUND, dtype=np.uint8)
    road = np.full((64, 96), SemanticClass.ROAD, dtype=np.uint8)
    probabilities = np.zeros((7, 16, 24), dtype=np.float32)
    probabilities[SemanticClass.GROUND] = 1 - share
    probabilities[SemanticClass.ROAD] = share

    def costs(mask: np.ndarray | SoftMask) -> np.ndarray:
        obs = observation_from_mask(mask, CAMERA, samples=256, class_weights=EQUAL)
        return swa_costs(particles, obs, smap).numpy().astype(np.float64)

    expected = (1 - share) * costs(ground) + share * costs(road)
    got = costs(SoftMask(ground, probabilities))
    assert np.abs(got - expected).max() < 1e-4 * max(1.0, np.abs(expected).max())
    assert np.abs(costs(ground) - costs(road)).max() > 0.1  # the two classes do differ


def test_roof_and_building_add_up_and_unlikely_channels_are_dropped() -> None:
    probabilities = np.zeros((7, 1, 2), dtype=np.float32)
    # position 0: roof 0.3 + building 0.3 (one channel, 0.6), road 0.35, water 0.05 (dropped)
    probabilities[[SemanticClass.ROOF, SemanticClass.BUILDING], 0, 0] = 0.3
    probabilities[SemanticClass.ROAD, 0, 0] = 0.35
    probabilities[SemanticClass.WATER, 0, 0] = 0.05
    # position 1: ignore-like mass only in classes below the threshold: no entry
    probabilities[:5, 0, 1] = 0.04  # road + vehicle: 0.08
    point, channel, share = soft_channels(
        probabilities, np.array([0.25, 0.75]), np.array([0.5, 0.5])
    )
    lut = class_channel_lut()
    got = dict(zip(channel.tolist(), share.tolist(), strict=True))
    assert point.tolist() == [0, 0]
    assert got == pytest.approx(
        {int(lut[SemanticClass.BUILDING]): 0.6 / 0.95, int(lut[SemanticClass.ROAD]): 0.35 / 0.95}
    )
    assert SOFT_MIN_SHARE > 0.05


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), points=st.integers(4, 200))
def test_soft_points_are_a_distribution_per_position(seed: int, points: int) -> None:
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 2, size=(7, 10, 14)).astype(np.float32)
    probabilities = np.exp(logits) / np.exp(logits).sum(axis=0)
    u, v = rng.uniform(0, 1, points), rng.uniform(0, 1, points)
    point, channel, share = soft_channels(probabilities, u, v)
    assert np.all(share >= SOFT_MIN_SHARE - 1e-9) and np.all(share <= 1 + 1e-9)
    assert np.all(np.diff(point) >= 0)  # grouped by position
    sums = np.bincount(point, weights=share, minlength=points)
    assert np.allclose(sums[np.unique(point)], 1.0)
    assert len(set(zip(point.tolist(), channel.tolist(), strict=True))) == len(point)
