"""The global moves: exploration, a recovery's re-seeding and draws with and without a
search cost, each changing only what it says."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch

from localization import initial
from localization.config import ExploreConfig, FilterConfig, RecoveryConfig, SearchConfig
from localization.maps import SemanticMap
from localization.moves import SearchMoves
from localization.search import Ranked
from localization.state import Measurement, Particles

TARGET = (150.0, 80.0)


def _distance(particles: Particles) -> torch.Tensor:
    """A search cost: working pixels from TARGET (lower is better)."""
    return torch.hypot(particles.col - TARGET[0], particles.row - TARGET[1])


def _moves(smap: SemanticMap, config: FilterConfig, seed: int = 0) -> SearchMoves:
    generator = torch.Generator()
    generator.manual_seed(seed)
    return SearchMoves(config.with_likelihood_scale("swa"), smap, generator)


def test_a_draw_is_the_best_of_its_candidates_or_uniform_without_a_search_cost(
    tiny_map: SemanticMap,
) -> None:
    moves = _moves(tiny_map, FilterConfig())
    searched = moves.draw(50, Measurement(_distance, _distance), 20_000, (100.0, 300.0))
    uniform = moves.draw(50, Measurement(_distance), 20_000, (100.0, 300.0))
    assert len(searched) == len(uniform) == 50
    assert float(_distance(searched).max()) < 10.0
    assert float(_distance(uniform).median()) > 30.0
    assert torch.equal(searched.log_w, torch.zeros(50))


@pytest.mark.parametrize("search", [True, False])
def test_exploring_replaces_the_lightest_particles(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator], search: bool
) -> None:
    config = FilterConfig(particles=1000, search=SearchConfig(explore=ExploreConfig(share=0.1)))
    cloud = initial.uniform(1000, tiny_map, (100.0, 300.0), seeded(0))
    cloud = cloud.replace(log_w=-torch.arange(1000, dtype=torch.float32))
    measurement = Measurement(_distance, _distance if search else None)
    explored = _moves(tiny_map, config).explore(cloud, measurement, (100, 300))
    assert len(explored) == 1000
    assert torch.equal(explored.col[:900], cloud.col[:900])  # the 900 heaviest, in order
    lightest_kept = -899.0
    weight = lightest_kept + (math.log(0.1) if search else 0.0)
    assert torch.allclose(explored.log_w[900:], torch.full((100,), weight))
    assert (float(_distance(explored.take(torch.arange(900, 1000))).max()) < 10.0) == search


def test_a_reseed_adds_fresh_particles_with_the_clouds_prior_mass(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    config = FilterConfig(particles=1000, recovery=RecoveryConfig(reseed_share=0.2))
    cloud = initial.uniform(1000, tiny_map, (100.0, 300.0), seeded(0))
    # the cloud after a flat view: its normalised prior (the filter passes the weights
    # before they are shifted to a maximum of 0), and a flat likelihood for the fresh ones
    log_w = torch.full((1000,), -math.log(1000))
    moves = _moves(tiny_map, config)
    particles, added = moves.reseed(
        cloud, log_w, lambda costs: torch.zeros_like(costs), Measurement(_distance), (100.0, 300.0)
    )
    assert added == 200 and len(particles) == 1200
    weights = particles.normalised_weights()
    assert float(weights[1000:].sum()) == pytest.approx(0.5, rel=1e-5)  # as much prior mass
    assert float(_distance(particles.take(torch.arange(1000, 1200))).max()) < float(
        _distance(cloud).median()
    )  # the best quarter of uniform candidates (reseed_candidates 4)


def test_particles_around_peaks_go_to_the_places_that_fit(tiny_map: SemanticMap) -> None:
    z = torch.zeros(2)
    peaks = Particles(torch.tensor([50.0, 250.0]), torch.tensor([50.0, 150.0]), z + 200, z, z)
    ranked = Ranked(peaks, torch.tensor([1.0, 1.5]))  # two scales of the likelihood apart
    drawn = _moves(tiny_map, FilterConfig()).around(ranked, 200, (100.0, 300.0))
    assert len(drawn) == 200 and torch.equal(drawn.log_w, torch.zeros(200))
    near_first = int((torch.hypot(drawn.col - 50, drawn.row - 50) < 20).sum())
    near_second = int((torch.hypot(drawn.col - 250, drawn.row - 150) < 20).sum())
    assert near_first + near_second == 200 and near_second >= 1  # every peak kept
    assert near_first / near_second == pytest.approx(math.exp(2.0), rel=0.1)
