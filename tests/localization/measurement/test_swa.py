"""The fused numba SWA kernel (CPU) against the torch path (the one CUDA runs)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from localization.maps import SemanticMap
from localization.measurement.swa import (
    locality_order,
    swa_costs,
    swa_costs_fused,
    swa_costs_torch,
)
from localization.observation import Observation
from localization.state import Particles
from mafs_tools.geo import Bounds, MapGeoref


def _random_map(seed: int, width: int = 240, height: int = 180) -> SemanticMap:
    """Blocky random classes (8 px blocks) so the distance fields vary in every channel."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 5, size=(height // 8 + 1, width // 8 + 1)).astype(np.uint8)
    labels = np.kron(blocks, np.ones((8, 8), dtype=np.uint8))[:height, :width]
    ids = np.array([0, 1, 2, 3, 4], dtype=np.uint8)  # MODEL_CLASSES ids
    georef = MapGeoref(width, height, Bounds(24.94, 60.17, 24.944, 60.1716))
    return SemanticMap.build(ids[labels], georef, resolution_m=georef.meters_per_pixel, clip_m=20)


def _random_observation(rng: np.random.Generator, points: int, device: str) -> Observation:
    weight = rng.uniform(0.2, 1.0, points)

    def t(values: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(values, dtype=dtype, device=device)

    return Observation(
        t(rng.uniform(-0.6, 0.6, points), torch.float32),
        t(rng.uniform(-0.45, 0.45, points), torch.float32),
        t(rng.integers(0, 5, points), torch.int64),
        t(weight / weight.sum(), torch.float32),
        torch.empty(0, device=device),
        1.0,
    )


def _random_particles(
    rng: np.random.Generator, n: int, smap: SemanticMap, device: str
) -> Particles:
    g = smap.georef

    def t(values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(values, dtype=torch.float32, device=device)

    # Some particles off the map so the clamped border (off-map cost) is exercised.
    return Particles(
        t(rng.uniform(-30, g.width + 30, n)),
        t(rng.uniform(-30, g.height + 30, n)),
        t(rng.uniform(20, 120, n)),
        t(rng.uniform(0, 360, n)),
        t(np.zeros(n)),
    )


DEVICES = ["cpu", *(["cuda"] if torch.cuda.is_available() else [])]
"""The torch path is what CUDA runs; CI has no GPU, so it runs there on CPU tensors."""


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_kernel_matches_the_torch_path(seed: int, device: str) -> None:
    rng = np.random.default_rng(seed)
    cpu_map = _random_map(seed)
    obs = _random_observation(rng, 300, "cpu")
    particles = _random_particles(rng, 2000, cpu_map, "cpu")
    fused = swa_costs_fused(particles, obs, cpu_map).numpy()
    on_device = Particles(
        *(getattr(particles, n).to(device) for n in ("col", "row", "alt", "yaw", "log_w"))
    )
    obs_device = Observation(
        obs.right.to(device), obs.forward.to(device), obs.channel.to(device),
        obs.weight.to(device), obs.values.to(device), obs.coverage,
    )  # fmt: skip
    torch_costs = swa_costs_torch(on_device, obs_device, cpu_map.to(device)).cpu().numpy()
    difference = np.abs(fused - torch_costs)
    # Only float32 summation order (and, rarely, a point within rounding of a pixel edge)
    # separates them; the costs themselves span 0 .. outside_px.
    assert torch_costs.max() - torch_costs.min() > 5
    assert np.median(difference) < 1e-5
    assert difference.max() < 0.05
    assert np.mean(difference > 1e-3) < 0.01


def test_fused_kernel_equals_a_plain_per_point_sum() -> None:
    """The kernel against the definition, in float64, at points far from pixel edges."""
    smap = _random_map(5)
    fields = smap.fields.numpy().astype(np.float64)
    obs = Observation(
        torch.tensor([0.0, 0.25, -0.25]),
        torch.tensor([0.0, 0.125, -0.375]),
        torch.tensor([1, 3, 4]),
        torch.tensor([0.5, 0.25, 0.25]),
        torch.empty(0),
        1.0,
    )
    # Particles at pixel centres with yaw 0 and altitude = 8 px per unit offset.
    mpp = smap.meters_per_pixel
    col = torch.tensor([10.5, 100.5, 230.5, -50.5])
    row = torch.tensor([20.5, 90.5, 170.5, 10.5])
    particles = Particles(col, row, torch.full((4,), 8 * mpp), torch.zeros(4), torch.zeros(4))
    costs = swa_costs_fused(particles, obs, smap).numpy()
    height, width = fields.shape[1:]
    for i in range(4):
        expected = 0.0
        for r, f, c, w in zip(obs.right, obs.forward, obs.channel, obs.weight, strict=True):
            x = float(col[i]) + 1 + 8 * float(r)
            y = float(row[i]) + 1 - 8 * float(f)
            xi = int(np.clip(np.floor(x), 0, width - 1))
            yi = int(np.clip(np.floor(y), 0, height - 1))
            expected += float(w) * fields[int(c), yi, xi]
        assert costs[i] == pytest.approx(expected, abs=1e-4)
    assert costs[3] == pytest.approx(smap.outside_px, abs=1e-4)  # the whole view is off the map


def test_fused_costs_do_not_depend_on_the_order_of_the_points() -> None:
    """The kernel sums exactly (integer weight units), so no summation order a compiler
    picks (a fresh or a disk-cached build, other vector units) can change a bit of it."""
    smap = _random_map(4)
    rng = np.random.default_rng(4)
    obs = _random_observation(rng, 1000, "cpu")
    particles = _random_particles(rng, 500, smap, "cpu")
    shuffled = torch.as_tensor(rng.permutation(1000))
    reordered = Observation(
        obs.right[shuffled], obs.forward[shuffled], obs.channel[shuffled],
        obs.weight[shuffled], obs.values, obs.coverage,
    )  # fmt: skip
    costs = swa_costs_fused(particles, obs, smap)
    assert torch.equal(swa_costs_fused(particles, reordered, smap), costs)
    assert costs.max() - costs.min() > 5


def test_swa_costs_selects_the_fused_kernel_on_cpu_and_handles_no_particles() -> None:
    smap = _random_map(3)
    rng = np.random.default_rng(3)
    obs = _random_observation(rng, 50, "cpu")
    particles = _random_particles(rng, 100, smap, "cpu")
    assert torch.equal(swa_costs(particles, obs, smap), swa_costs_fused(particles, obs, smap))
    empty = swa_costs(particles.take(torch.arange(0)), obs, smap)
    assert empty.shape == (0,)


def test_locality_order_is_a_permutation_grouped_by_cell() -> None:
    rng = np.random.default_rng(0)
    col = rng.uniform(-100, 1000, 500).astype(np.float32)
    row = rng.uniform(-100, 800, 500).astype(np.float32)
    order = locality_order(col, row)
    assert np.array_equal(np.sort(order), np.arange(500))
    cells = np.floor_divide(row[order], 64) * 10_000 + np.floor_divide(col[order], 64)
    assert np.all(np.diff(cells) >= 0)


NAN, INF = float("nan"), float("inf")
BAD_POSES = {
    # name: (col, row, alt_m, yaw_deg) of a particle whose projection is not a number
    "NaN column": (NAN, 10.0, 50.0, 0.0),
    "NaN row": (10.0, NAN, 50.0, 0.0),
    "NaN altitude": (10.0, 10.0, NAN, 0.0),
    "infinite column": (INF, 10.0, 50.0, 0.0),
    "infinite altitude": (10.0, 10.0, INF, 0.0),
    "infinite yaw": (10.0, 10.0, 50.0, INF),
    "1e30 m altitude": (10.0, 10.0, 1e30, 0.0),
}


@pytest.mark.parametrize("cost", [swa_costs_fused, swa_costs_torch], ids=["fused", "torch"])
@pytest.mark.filterwarnings("error")
def test_a_pose_that_is_not_a_number_costs_the_off_map_border(cost) -> None:
    """A NaN or infinite pose (from a setting or a sensor gone wrong) never indexes
    outside the fields (the kernel read out of bounds: a segfault; the torch path raised
    IndexError): its points land on the border, so it costs the off-map cost, and the
    other particles' costs do not change."""
    smap = _random_map(5)
    rng = np.random.default_rng(5)
    obs = _random_observation(rng, 200, "cpu")
    good = _random_particles(rng, 50, smap, "cpu")
    bad = torch.tensor(list(BAD_POSES.values()), dtype=torch.float32).T
    mixed = Particles(
        *(
            torch.cat([g, b])
            for g, b in zip((good.col, good.row, good.alt, good.yaw), bad, strict=True)
        ),
        torch.zeros(50 + len(BAD_POSES)),
    )
    costs = cost(mixed, obs, smap)
    assert torch.allclose(costs[:50], cost(good, obs, smap), atol=1e-4)
    assert costs[50:].tolist() == pytest.approx([smap.outside_px] * len(BAD_POSES), abs=1e-4)
