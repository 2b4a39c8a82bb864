"""The structured global search: every translation at once equals the pose-by-pose cost,
its best pose is the brute-force best of the grid, and a map of identical blocks with
one unique feature is solved from a uniform start."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from numpy.typing import NDArray

from localization.config import (
    AdaptiveConfig,
    AltitudeConfig,
    FilterConfig,
    GridConfig,
    MotionNoise,
    SearchConfig,
)
from localization.correlation import (
    CoarseFields,
    MapCorrelator,
    PoseGrid,
    grid_peaks,
    reach_cells,
    translation_costs,
)
from localization.filter import ParticleFilter
from localization.maps import SemanticMap
from localization.measurement.swa import swa_costs
from localization.motion import Odometry
from localization.observation import Observation, frame_offsets, observation_from_mask
from localization.state import Measurement, Particles
from mafs_tools.camera import Camera
from mafs_tools.geo import Bounds, MapGeoref

CAMERA = Camera("test", 1600, 900, 73.7)
VIEW = (160, 90)


def _map(labels: NDArray[np.uint8]) -> SemanticMap:
    """``labels`` on a grid of about 0.93 m per pixel (at 60 deg N)."""
    height, width = labels.shape
    georef = MapGeoref(
        width, height, Bounds(24.94, 60.17, 24.94 + width / 60_000, 60.17 + height / 120_000)
    )
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=30)


def _random_town(
    rng: np.random.Generator, height: int, width: int, houses: int
) -> NDArray[np.uint8]:
    labels = np.zeros((height, width), dtype=np.uint8)
    for _ in range(houses):
        r, c = rng.integers(0, height - 8), rng.integers(0, width - 8)
        h, w = rng.integers(4, 10, 2)
        labels[r : r + h, c : c + w] = rng.choice([1, 1, 3, 2])
    return labels


def _render(
    smap: SemanticMap, col: float, row: float, yaw_deg: float, alt_m: float
) -> NDArray[np.uint8]:
    """The clean nadir view of the working grid's labels from a pose."""
    width, height = VIEW
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    right, forward = frame_offsets(x, y, width, height, CAMERA.hfov_deg)
    yaw = math.radians(yaw_deg)
    east = (forward * math.sin(yaw) + right * math.cos(yaw)) * alt_m
    north = (forward * math.cos(yaw) - right * math.sin(yaw)) * alt_m
    c = np.floor(col + east / smap.meters_per_pixel).astype(int)
    r = np.floor(row - north / smap.meters_per_pixel).astype(int)
    inside = (c >= 0) & (r >= 0) & (c < smap.labels.shape[1]) & (r < smap.labels.shape[0])
    view = np.full((height, width), 255, dtype=np.uint8)
    view[inside] = smap.labels[r[inside], c[inside]]
    return view


def _cell_poses(coarse: CoarseFields, yaw: float, alt: float) -> Particles:
    """One particle at every coarse cell's centre (row-major), at ``yaw`` and ``alt``."""
    rows, cols = coarse.shape
    r, c = np.divmod(np.arange(rows * cols), cols)
    n = rows * cols
    return Particles(
        torch.as_tensor((c + 0.5) * coarse.factor, dtype=torch.float32),
        torch.as_tensor((r + 0.5) * coarse.factor, dtype=torch.float32),
        torch.full((n,), alt),
        torch.full((n,), yaw),
        torch.zeros(n),
    )


@pytest.fixture
def small_case() -> tuple[SemanticMap, Observation]:
    rng = np.random.default_rng(3)
    smap = _map(_random_town(rng, 90, 120, 60))
    view = _render(smap, 61.3, 40.7, 33.0, 30.0)
    return smap, observation_from_mask(view, CAMERA, samples=64)


def test_every_translation_at_once_equals_the_cost_pose_by_pose(
    small_case: tuple[SemanticMap, Observation],
) -> None:
    smap, obs = small_case
    mpp = smap.meters_per_pixel
    coarse = CoarseFields.build(smap, 1, reach_cells(obs, 40.0, mpp))
    yaws = np.array([0.0, 33.0, 250.0])
    for alt in (26.0, 30.0, 35.0):
        at_once = translation_costs(coarse, obs, yaws, alt, mpp)
        for y, yaw in enumerate(yaws):
            one_by_one = swa_costs(_cell_poses(coarse, float(yaw), alt), obs, smap).numpy()
            close = np.isclose(at_once[y].reshape(-1), one_by_one, atol=1e-3)
            # a point within float rounding of a pixel edge may land on the other side
            assert close.mean() > 0.995


def test_the_exhaustive_search_finds_the_brute_force_best_pose_of_the_grid(
    small_case: tuple[SemanticMap, Observation],
) -> None:
    smap, obs = small_case
    mpp = smap.meters_per_pixel
    coarse = CoarseFields.build(smap, 1, reach_cells(obs, 40.0, mpp))
    grid = PoseGrid(np.array([0.0, 30.0, 33.0, 36.0, 180.0]), np.array([27.0, 30.0, 33.0]))
    best = grid_peaks(coarse, obs, grid, mpp, keep=1)
    brute = Particles.concat(
        [_cell_poses(coarse, float(y), float(a)) for a in grid.alts_m for y in grid.yaws_deg]
    )
    costs = swa_costs(brute, obs, smap)
    winner = int(torch.argmin(costs))
    assert float(best.particles.col[0]) == float(brute.col[winner])
    assert float(best.particles.row[0]) == float(brute.row[winner])
    assert float(best.particles.yaw[0]) == float(brute.yaw[winner])
    assert float(best.particles.alt[0]) == float(brute.alt[winner])
    assert float(best.costs[0]) == pytest.approx(float(costs[winner]), abs=1e-3)
    # and that pose is the truth's cell (the view was taken at pixel (61.3, 40.7))
    assert (int(best.particles.col[0]), int(best.particles.row[0])) == (61, 40)


def _blocks_map(unique: tuple[int, int]) -> tuple[SemanticMap, int]:
    """10 x 6 identical 48-px blocks of a random town (about 450 x 270 m); a 10 x 10 px
    pond (water) only in block ``unique`` (column, row of blocks). Returns the map and
    the block size."""
    block = _random_town(np.random.default_rng(0), 48, 48, 14)
    labels = np.tile(block, (6, 10))
    bc, br = unique
    labels[br * 48 + 20 : br * 48 + 30, bc * 48 + 20 : bc * 48 + 30] = 6
    return _map(labels), 48


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identical_blocks_with_one_unique_feature_are_solved_from_a_uniform_start(
    seed: int,
) -> None:
    smap, size = _blocks_map(unique=(5, 3))
    mpp = smap.meters_per_pixel
    alt = 45.0
    config = FilterConfig(
        particles=3000,
        adaptive=AdaptiveConfig(min_particles=1500),
        altitude=AltitudeConfig(range_m=(30.0, 80.0)),
        motion=MotionNoise(position_m=1.0, altitude_m=0.5, yaw_deg=1.0),
        search=SearchConfig(grid=GridConfig(cell_m=3.0, peaks=64)),
    ).with_likelihood_scale("swa")
    pf = ParticleFilter(config, smap, seed=seed)
    pf.initialise()
    col, row, yaw = 5 * size + 25.0, 3 * size + 40.0, 20.0
    errors, converged = [], []
    for frame in range(6):
        if frame:
            col += 3.0 * math.sin(math.radians(yaw)) / mpp
            row -= 3.0 * math.cos(math.radians(yaw)) / mpp
        view = _render(smap, col, row, yaw, alt)
        obs = observation_from_mask(view, CAMERA, samples=512)
        coarse = observation_from_mask(view, CAMERA, samples=128)
        result = pf.step(
            None if frame == 0 else Odometry(forward_m=3.0),
            Measurement(
                lambda p, o=obs: swa_costs(p, o, smap),
                lambda p, o=coarse: swa_costs(p, o, smap),
                coarse,
            ),
        )
        e = result.estimate.mode
        errors.append(math.hypot(e.col - col, e.row - row) * mpp)
        converged.append(result.estimate.converged)
    # the first frame's best place is the true one (the best of 400,000 uniform poses,
    # search.grid.enabled false, lands 8-9 m off on these seeds)
    assert errors[0] < 3.0
    assert converged[3] and max(errors[2:]) < 3.0  # declared after 3 frames on one mode


def test_the_correlator_widens_its_border_for_a_higher_view(
    small_case: tuple[SemanticMap, Observation],
) -> None:
    smap, obs = small_case
    correlator = MapCorrelator(smap, GridConfig(cell_m=2.0))
    low = correlator.coarse(obs, 20.0)
    assert correlator.coarse(obs, 15.0) is low
    high = correlator.coarse(obs, 80.0)
    assert high.pad > low.pad and high.shape == low.shape


@pytest.mark.parametrize("factor", [1, 3, 7])
def test_coarse_fields_are_block_means_with_the_off_map_cost_beyond_the_edge(
    small_case: tuple[SemanticMap, Observation], factor: int
) -> None:
    smap, _ = small_case
    coarse = CoarseFields.build(smap, factor, pad=2)
    interior = smap.interior.numpy().astype(np.float64)
    rows, cols = coarse.shape
    assert (rows, cols) == (-(-90 // factor), -(-120 // factor))
    padded = np.full((5, rows * factor, cols * factor), float(smap.outside_px))
    padded[:, :90, :120] = interior
    means = padded.reshape(5, rows, factor, cols, factor).mean(axis=(2, 4))
    assert np.allclose(coarse.values[:, 2:-2, 2:-2], means, atol=1e-4)
    assert np.all(coarse.values[:, :2] == smap.outside_px)
