"""The global search: ranking uniform candidates, local refinement, scattering."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from localization.config import MotionNoise
from localization.maps import SemanticMap
from localization.motion import Odometry, predict
from localization.search import Ranked, best_of_uniform, refine, retrace, scatter, sequence_cost
from localization.state import CostFunction, Particles

TARGET = (150.0, 80.0, 120.0, 40.0)
"""(col px, row px, altitude m, yaw deg) of the synthetic cost's minimum on ``tiny_map``."""


def _bowl(particles: Particles) -> torch.Tensor:
    """A cost with one minimum at :data:`TARGET`: px, metres and degrees alike."""
    col, row, alt, yaw = TARGET
    dyaw = torch.remainder(particles.yaw - yaw + 180.0, 360.0) - 180.0
    return torch.sqrt(
        (particles.col - col) ** 2 + (particles.row - row) ** 2 + (particles.alt - alt) ** 2
        + dyaw**2
    )  # fmt: skip


def test_best_of_uniform_keeps_the_lowest_costs_in_order_and_in_range(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    ranked = best_of_uniform(50_000, 40, _bowl, tiny_map, (100.0, 200.0), seeded(3))
    assert len(ranked) == 40
    assert torch.equal(ranked.costs, _bowl(ranked.particles))
    assert torch.all(ranked.costs[1:] >= ranked.costs[:-1])
    p = ranked.particles
    assert bool(((p.col >= 0) & (p.col <= 300) & (p.row >= 0) & (p.row <= 200)).all())
    assert bool(((p.alt >= 100) & (p.alt <= 200)).all())
    # 50,000 draws in a 300 x 200 x 100 x 360 box: the best lies within a few units
    assert float(ranked.costs[0]) < 15.0
    # the same seed, the same candidates
    again = best_of_uniform(50_000, 40, _bowl, tiny_map, (100.0, 200.0), seeded(3))
    assert torch.equal(again.particles.col, p.col) and torch.equal(again.costs, ranked.costs)


def test_best_of_uniform_chunks_keep_the_lowest_of_all_candidates(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator], monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[torch.Tensor] = []

    def recorded(particles: Particles) -> torch.Tensor:
        seen.append(_bowl(particles))
        return seen[-1]

    monkeypatch.setattr("localization.search.SEARCH_CHUNK", 700)
    ranked = best_of_uniform(3000, 25, recorded, tiny_map, (100.0, 200.0), seeded(1))
    assert [len(costs) for costs in seen] == [700, 700, 700, 700, 200]
    assert torch.equal(ranked.costs, torch.sort(torch.cat(seen)).values[:25])
    assert best_of_uniform(10, 25, _bowl, tiny_map, (100.0, 200.0), seeded(1)).costs.shape == (10,)


def test_refine_moves_candidates_downhill_and_never_uphill(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    start = best_of_uniform(20_000, 30, _bowl, tiny_map, (100.0, 200.0), seeded(5))
    refined = refine(start, _bowl, 1.0, (100.0, 200.0), seeded(6))
    assert len(refined) == len(start)
    assert torch.equal(refined.costs, _bowl(refined.particles))
    # per rank, the refined costs are no higher (each candidate only ever moves down)
    assert torch.all(refined.costs <= start.costs + 1e-6)
    assert float(refined.costs.mean()) < 0.8 * float(start.costs.mean())
    assert torch.all(refined.costs[1:] >= refined.costs[:-1])


@settings(max_examples=25, deadline=None)
@given(
    copies=st.integers(1, 6),
    count=st.integers(1, 5),
    seed=st.integers(0, 2**16),
)
def test_scatter_is_copy_major_and_keeps_the_altitude_range(
    copies: int, count: int, seed: int
) -> None:
    g = torch.Generator().manual_seed(seed)
    base = Particles(
        torch.arange(count, dtype=torch.float32) * 1000.0,
        torch.zeros(count),
        torch.full((count,), 101.0),
        torch.full((count,), 359.0),
        torch.zeros(count),
    )
    spread = scatter(base, copies, (2.0, 5.0, 3.0), 0.5, (100.0, 110.0), g)
    assert len(spread) == copies * count
    owner = torch.round(spread.col / 1000.0).reshape(copies, count)
    assert torch.equal(owner, torch.arange(count, dtype=torch.float32).expand(copies, count))
    assert bool(((spread.alt >= 100.0) & (spread.alt <= 110.0)).all())
    assert bool(((spread.yaw >= 0.0) & (spread.yaw < 360.0)).all())
    assert torch.equal(spread.log_w, torch.zeros(copies * count))


def test_ranked_take_keeps_costs_with_their_poses() -> None:
    p = Particles(*(torch.arange(4, dtype=torch.float32) for _ in range(4)), torch.zeros(4))
    ranked = Ranked(p, torch.tensor([3.0, 1.0, 2.0, 0.0])).take(torch.tensor([3, 1]))
    assert ranked.costs.tolist() == [0.0, 1.0] and ranked.particles.col.tolist() == [3.0, 1.0]


def test_retrace_undoes_the_motion_models_prediction(
    seeded: Callable[..., torch.Generator],
) -> None:
    g = seeded(2)
    n = 200
    start = Particles(
        torch.rand(n, generator=g) * 300,
        torch.rand(n, generator=g) * 200,
        100 + torch.rand(n, generator=g) * 100,
        torch.rand(n, generator=g) * 360,
        torch.zeros(n),
    )
    odometry = Odometry(forward_m=12.0, right_m=-3.0, dyaw_deg=7.5, dalt_m=2.0)
    silent = MotionNoise(position_m=0.0, relative=0.0, altitude_m=0.0, yaw_deg=0.0)
    moved = predict(start, odometry, silent, 0.5, g)
    back = retrace(moved, odometry, 0.5)
    assert torch.allclose(back.col, start.col, atol=1e-3)
    assert torch.allclose(back.row, start.row, atol=1e-3)
    assert torch.allclose(back.alt, start.alt, atol=1e-4)
    dyaw = torch.remainder(back.yaw - start.yaw + 180, 360) - 180
    assert float(dyaw.abs().max()) < 1e-3


def test_sequence_cost_reads_each_frame_where_the_pose_was() -> None:
    """Frame costs that are the distance from a per-frame target: a pose that followed
    the targets costs 0 over the sequence; the trace stops at the flight's first frame."""
    step = Odometry(forward_m=10.0)  # north, 1 px per metre

    def at(row: float) -> CostFunction:
        return lambda p: (p.row - row).abs() + p.col.abs()

    frames = [(at(100.0), None), (at(90.0), step), (at(80.0), step)]
    pose = Particles(*(torch.tensor([v]) for v in (0.0, 80.0, 100.0, 0.0, 0.0)))
    assert float(sequence_cost(frames, 1.0)(pose)[0]) == pytest.approx(0.0, abs=1e-4)
    off = pose.replace(row=torch.tensor([83.0]))
    assert float(sequence_cost(frames, 1.0)(off)[0]) == pytest.approx(3.0, abs=1e-4)
    # the oldest frame's odometry is ignored: the trace stops there
    assert float(sequence_cost(frames[1:], 1.0)(off)[0]) == pytest.approx(3.0, abs=1e-4)
    with pytest.raises(ValueError):
        sequence_cost([], 1.0)
