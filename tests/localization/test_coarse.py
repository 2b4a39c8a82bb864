"""Coarse-to-fine weighing (:mod:`localization.coarse`) against the full evaluation."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr

from localization.coarse import CoarseToFine, coarse_to_fine, kept_count
from localization.config import AdaptiveConfig, FilterConfig, LikelihoodConfig
from localization.filter import ParticleFilter
from localization.maps import MODEL_CLASSES, SemanticMap, class_channel_lut
from localization.measurement.projection import project
from localization.measurement.swa import FieldLevel, level_costs, swa_costs, swa_costs_torch
from localization.motion import Odometry
from localization.names import LIKELIHOOD_SCALE
from localization.observation import Observation
from localization.state import Measurement, Particles
from mafs_tools.errors import ConfigError
from mafs_tools.geo import Bounds, MapGeoref

TRUE = (150.0, 110.0, 60.0, 30.0)
"""The synthetic view's true pose: column, row (working px), altitude (m), yaw (deg)."""


def _map(seed: int = 0) -> SemanticMap:
    """320 x 240 px of 24-px blocks of random classes (every channel's field varies; a
    block is some cells of the coarse level, as a house or a road is on a real map)."""
    rng = np.random.default_rng(seed)
    ids = np.array([int(c) for c in MODEL_CLASSES], dtype=np.uint8)
    blocks = ids[rng.integers(0, len(ids), size=(10, 14))]
    labels = np.kron(blocks, np.ones((24, 24), dtype=np.uint8))[:240, :320]
    georef = MapGeoref(320, 240, Bounds(24.94, 60.17, 24.9453, 60.1722))
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=20)


def _pose(col: float, row: float, alt: float, yaw: float) -> Particles:
    def t(v: float) -> torch.Tensor:
        return torch.tensor([v], dtype=torch.float32)

    return Particles(t(col), t(row), t(alt), t(yaw), t(0.0))


def _view(smap: SemanticMap, points: int, seed: int) -> Observation:
    """``points`` sample points whose classes are the map's under the true pose (that
    pose costs 0)."""
    rng = np.random.default_rng(seed)
    right = torch.as_tensor(rng.uniform(-0.5, 0.5, points), dtype=torch.float32)
    forward = torch.as_tensor(rng.uniform(-0.4, 0.4, points), dtype=torch.float32)
    weight = torch.full((points,), 1.0 / points)
    obs = Observation(right, forward, torch.zeros(points, dtype=torch.int64), weight, right, 1.0)
    cols, rows = project(_pose(*TRUE), obs, smap.meters_per_pixel)
    labels = smap.labels[rows[0].long().numpy(), cols[0].long().numpy()]
    channel = torch.as_tensor(class_channel_lut()[labels], dtype=torch.int64)
    return Observation(right, forward, channel, weight, torch.empty(0), 1.0)


def _cloud(smap: SemanticMap, n: int, seed: int) -> Particles:
    """Half uniform over the map, half within 15 px / 10 m / 15 deg of the true pose."""
    rng = np.random.default_rng(seed)
    half = n // 2
    col, row, alt, yaw = TRUE
    h, w = smap.labels.shape

    def t(values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(values, dtype=torch.float32)

    return Particles(
        t(np.r_[rng.uniform(0, w, half), col + rng.uniform(-15, 15, n - half)]),
        t(np.r_[rng.uniform(0, h, half), row + rng.uniform(-15, 15, n - half)]),
        t(np.r_[rng.uniform(40, 80, half), alt + rng.uniform(-10, 10, n - half)]),
        t(np.r_[rng.uniform(0, 360, half), yaw + rng.uniform(-15, 15, n - half)]),
        torch.zeros(n),
    )


def _weights(costs: torch.Tensor) -> np.ndarray:
    return torch.softmax(-costs.double() / LIKELIHOOD_SCALE["swa"], 0).numpy()


Scene = tuple[SemanticMap, Observation, Observation, FieldLevel]
"""The map, the fine and the coarse views of the true pose, the map's coarse level."""


@pytest.fixture(scope="module")
def scene() -> Scene:
    smap = _map()
    return smap, _view(smap, 600, seed=1), _view(smap, 120, seed=2), FieldLevel.of(smap)


def _c2f(scene: Scene, particles: Particles, keep: float) -> CoarseToFine:
    smap, fine, coarse, level = scene
    return coarse_to_fine(
        particles,
        partial(swa_costs, obs=fine, semantic_map=smap),
        partial(level_costs, obs=coarse, level=level),
        lambda c: -c / LIKELIHOOD_SCALE["swa"],
        keep,
    )


def test_it_picks_the_best_particle_of_the_dense_evaluation(scene: Scene) -> None:
    smap, fine, _, _ = scene
    particles = Particles.concat([_cloud(smap, 2000, seed=3), _pose(*TRUE)])
    dense = swa_costs(particles, fine, smap)
    scored = _c2f(scene, particles, keep=0.1)
    assert int(torch.argmin(dense)) == len(particles) - 1  # the true pose, cost 0
    assert int(torch.argmin(scored.costs)) == int(torch.argmin(dense))
    assert float(scored.costs[-1]) == 0.0


def test_the_kept_costs_are_the_dense_ones_bit_for_bit(scene: Scene) -> None:
    smap, fine, _, _ = scene
    particles = _cloud(smap, 3000, seed=4)
    dense = swa_costs(particles, fine, smap)
    scored = _c2f(scene, particles, keep=0.2)
    assert len(scored.kept) == kept_count(3000, 0.2) == 600
    assert torch.equal(scored.kept, torch.sort(scored.kept).values)
    assert torch.equal(scored.costs[scored.kept], dense[scored.kept])
    # The kept set is the best 20 % by the coarse cost (equal prior weights).
    dropped = torch.ones(3000, dtype=torch.bool)
    dropped[scored.kept] = False
    assert float(scored.coarse[scored.kept].max()) <= float(scored.coarse[dropped].min())


def test_dropped_particles_keep_the_coarse_ranking_on_the_fine_scale(scene: Scene) -> None:
    smap = scene[0]
    particles = _cloud(smap, 3000, seed=5)
    scored = _c2f(scene, particles, keep=0.2)
    dropped = torch.ones(3000, dtype=torch.bool)
    dropped[scored.kept] = False
    derived = scored.costs[dropped]
    expected = (scored.coarse[dropped] + scored.shift).clamp(min=0.0)
    assert torch.equal(derived, expected)
    kept_fine = scored.costs[scored.kept]
    shift = float(torch.median(kept_fine - scored.coarse[scored.kept]))
    assert scored.shift == pytest.approx(shift)
    assert scored.shift > 0  # chosen for low coarse costs: their fine costs are higher


def test_the_weights_rank_as_the_dense_ones(scene: Scene) -> None:
    smap, fine, _, _ = scene
    particles = _cloud(smap, 4000, seed=6)
    ours = _weights(_c2f(scene, particles, keep=0.2).costs)
    theirs = _weights(swa_costs(particles, fine, smap))
    best = np.argsort(-theirs, kind="stable")[:400]
    assert spearmanr(ours, theirs).statistic >= 0.97
    assert spearmanr(ours[best], theirs[best]).statistic >= 0.97
    # The coarse cost alone ranks worse: the kept set's fine costs do the work.
    coarse_only = _weights(_c2f(scene, particles, keep=0.2).coarse)
    assert (
        spearmanr(coarse_only[best], theirs[best]).statistic
        < spearmanr(ours[best], theirs[best]).statistic
    )


def test_keeping_everything_is_the_dense_evaluation(scene: Scene) -> None:
    smap, fine, _, _ = scene
    particles = _cloud(smap, 500, seed=7)
    scored = _c2f(scene, particles, keep=1.0)
    assert torch.equal(scored.costs, swa_costs(particles, fine, smap))
    assert kept_count(0, 0.5) == 0
    assert kept_count(10, 0.01) == 1
    assert kept_count(10, 0.25) == 3
    assert kept_count(100, 0.1, least=30) == 30
    assert kept_count(100, 0.5, least=30) == 50
    assert kept_count(20, 0.1, least=30) == 20


def test_the_coarse_level_averages_blocks_and_keeps_the_border() -> None:
    smap = _map()
    one = FieldLevel.of(smap, 1)
    assert torch.equal(one.fields, smap.fields)
    level = FieldLevel.of(smap, 4)
    c, h, w = smap.fields.shape
    assert level.fields.shape == (c, -(-(h - 2) // 4) + 2, -(-(w - 2) // 4) + 2)
    assert level.meters_per_pixel == pytest.approx(4 * smap.meters_per_pixel)
    block = smap.fields[2, 1 + 8 : 1 + 12, 1 + 20 : 1 + 24].float().mean()
    assert int(level.fields[2, 1 + 2, 1 + 5]) == round(float(block))
    assert bool((level.fields[:, 0, :] == smap.outside_px).all())
    with pytest.raises(ValueError, match=">= 1"):
        FieldLevel.of(smap, 0)


@pytest.mark.parametrize("factor", [4, 7])
def test_the_level_built_in_strips_is_the_level_built_at_once(factor: int) -> None:
    smap = _map()
    whole = FieldLevel.of(smap, factor, strip_rows=10_000)
    for strip_rows in (1, 3, 7):
        assert torch.equal(FieldLevel.of(smap, factor, strip_rows=strip_rows).fields, whole.fields)
    # The last block (cut by the 240 x 320 map at factor 7) repeats its last row and column.
    inner = smap.fields[1, 1:-1, 1:-1].float()
    h, w = inner.shape
    rows, cols = slice((h - 1) // factor * factor, h), slice((w - 1) // factor * factor, w)
    block = torch.nn.functional.pad(
        inner[rows, cols][None, None],
        (0, factor - (cols.stop - cols.start), 0, factor - (rows.stop - rows.start)),
        mode="replicate",
    )
    assert int(whole.fields[1, -2, -2]) == round(float(block.mean()))


def test_the_level_costs_approximate_the_full_costs(scene: Scene) -> None:
    smap, fine, _, level = scene
    particles = _cloud(smap, 2000, seed=8)
    full = swa_costs(particles, fine, smap).numpy()
    coarse = level_costs(particles, fine, level).numpy()
    assert spearmanr(full, coarse).statistic > 0.97
    assert np.median(np.abs(full - coarse)) < 1.0  # working px


def test_the_level_is_read_alike_by_the_torch_path(scene: Scene) -> None:
    # The CUDA path (run here on CPU tensors) reads a level as the fused kernel does.
    smap, fine, _, level = scene
    particles = _cloud(smap, 500, seed=9)
    scaled = particles.replace(col=particles.col / level.factor, row=particles.row / level.factor)
    torch_path = swa_costs_torch(scaled, fine, level)
    assert torch.allclose(torch_path, level_costs(particles, fine, level), atol=0.05)


@pytest.mark.parametrize("keep", [0.0, -0.1, 1.5, float("nan")])
def test_the_keep_share_is_checked(keep: float) -> None:
    with pytest.raises(ConfigError, match="coarse_keep"):
        LikelihoodConfig(coarse_keep=keep)
    with pytest.raises(ConfigError, match="coarse_min_kept"):
        LikelihoodConfig(coarse_min_kept=0)


def _run(
    scene: Scene, keep: float, with_coarse: bool, seed: int = 3, least: int = 100
) -> torch.Tensor:
    smap, fine, coarse, level = scene
    config = FilterConfig(
        particles=3000,
        likelihood=LikelihoodConfig(coarse_keep=keep, coarse_min_kept=least),
        adaptive=AdaptiveConfig(min_particles=1500),
    )
    pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=seed)
    pf.initialise()
    for frame in range(4):
        measurement = Measurement(
            partial(swa_costs, obs=fine, semantic_map=smap),
            coarse=partial(level_costs, obs=coarse, level=level) if with_coarse else None,
        )
        pf.step(None if frame == 0 else Odometry(forward_m=0.0), measurement)
    assert pf.particles is not None
    p = pf.particles
    return torch.stack([p.col, p.row, p.alt, p.yaw, p.log_w])


def test_the_filter_off_or_without_a_coarse_cost_is_the_dense_filter(scene: Scene) -> None:
    dense = _run(scene, keep=1.0, with_coarse=False)
    assert torch.equal(_run(scene, keep=1.0, with_coarse=True), dense)
    assert torch.equal(_run(scene, keep=0.15, with_coarse=False), dense)
    assert torch.equal(_run(scene, keep=0.15, with_coarse=True, least=3000), dense)
    assert not torch.equal(_run(scene, keep=0.15, with_coarse=True), dense)


def test_the_filter_coarse_to_fine_is_reproducible(scene: Scene) -> None:
    first = _run(scene, keep=0.15, with_coarse=True)
    assert torch.equal(_run(scene, keep=0.15, with_coarse=True), first)
    assert not torch.equal(_run(scene, keep=0.15, with_coarse=True, seed=4), first)
