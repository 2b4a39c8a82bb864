"""The filter loop gives the same bits whatever the torch thread count."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from functools import partial

import numpy as np
import pytest
import torch

from localization.config import AdaptiveConfig, FilterConfig
from localization.filter import ParticleFilter, StepResult
from localization.maps import SemanticMap
from localization.measurement.swa import swa_costs
from localization.motion import Odometry
from localization.observation import Observation
from localization.state import Measurement, Particles
from mafs_tools.geo import Bounds, MapGeoref


def _blocky_map(seed: int) -> SemanticMap:
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 5, size=(31, 41)).astype(np.uint8)
    labels = np.kron(blocks, np.ones((8, 8), dtype=np.uint8))[:240, :320]
    georef = MapGeoref(320, 240, Bounds(24.94, 60.17, 24.9453, 60.1722))
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=20)


def _observation(seed: int, points: int = 200) -> Observation:
    rng = np.random.default_rng(seed)
    weight = rng.uniform(0.2, 1.0, points)
    return Observation(
        torch.as_tensor(rng.uniform(-0.6, 0.6, points), dtype=torch.float32),
        torch.as_tensor(rng.uniform(-0.45, 0.45, points), dtype=torch.float32),
        torch.as_tensor(rng.integers(0, 5, points), dtype=torch.int64),
        torch.as_tensor(weight / weight.sum(), dtype=torch.float32),
        torch.empty(0),
        1.0,
    )


def _run(threads: int, particles: int) -> tuple[list[StepResult], torch.Tensor]:
    smap = _blocky_map(0)
    before = torch.get_num_threads()
    # numba's first parallel kernel resets the OpenMP thread count torch reads: launch
    # it before choosing the count, so the run really has ``threads`` threads.
    swa_costs(
        ParticleFilter(FilterConfig().with_likelihood_scale("swa"), smap).initialise(),
        _observation(0),
        smap,
    )
    torch.set_num_threads(threads)
    try:
        config = FilterConfig(
            particles=particles, adaptive=AdaptiveConfig(min_particles=particles // 2)
        )
        pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=3)
        pf.initialise()
        results = []
        for frame in range(4):
            obs = _observation(frame)
            odometry = None if frame == 0 else Odometry(forward_m=4.0, dyaw_deg=2.0)
            cost = partial(swa_costs, obs=obs, semantic_map=smap)
            results.append(pf.step(odometry, Measurement(cost)))
        assert pf.particles is not None
        state = torch.stack([pf.particles.col, pf.particles.row, pf.particles.alt])
    finally:
        torch.set_num_threads(before)
    return results, state


def test_one_and_two_torch_threads_give_the_same_run_bit_for_bit() -> None:
    # Above 32,768 elements torch splits a 1-D sum across threads, so a filter that
    # summed its weights on the caller's threads drifted with the thread count (a serial
    # run against a --jobs worker with its share of the cores).
    one, one_state = _run(1, 40_000)
    two, two_state = _run(2, 40_000)
    assert torch.equal(one_state, two_state)
    assert repr(one) == repr(two)  # repr: NaN estimate costs compare equal
    assert len({r.estimate.mode.col for r in one}) > 1  # the estimate moved: a real run


def test_a_step_leaves_the_callers_thread_setting() -> None:
    smap = _blocky_map(1)
    config = FilterConfig(particles=500, adaptive=AdaptiveConfig(min_particles=100))
    pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=0)
    pf.initialise()
    seen: list[int] = []

    def cost(particles: Particles) -> torch.Tensor:
        seen.append(torch.get_num_threads())
        return swa_costs(particles, _observation(0), smap)

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        pf.step(None, Measurement(cost))
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert after == 2
    assert seen and set(seen) == {2}  # the measurement runs on the caller's threads


@pytest.fixture
def library_logging() -> Iterator[None]:
    """The ``localization`` logger as a library user finds it (``mafs -v`` in an earlier
    test configures it with a handler of its own), restored after the test."""
    logger = logging.getLogger("localization")
    saved = (logger.handlers, logger.level, logger.propagate)
    logger.handlers, logger.level, logger.propagate = [], logging.NOTSET, True
    yield
    logger.handlers, logger.level, logger.propagate = saved


@pytest.mark.usefixtures("library_logging")
def test_the_filter_logs_each_frame_at_debug_and_prints_nothing(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    smap = _blocky_map(2)
    config = FilterConfig(particles=300, adaptive=AdaptiveConfig(min_particles=100))
    pf = ParticleFilter(config.with_likelihood_scale("swa"), smap, seed=0)
    pf.initialise()
    cost = partial(swa_costs, obs=_observation(0), semantic_map=smap)
    with caplog.at_level(logging.DEBUG, logger="localization"):
        pf.step(None, Measurement(cost))
        pf.step(Odometry(forward_m=4.0), Measurement(cost))
    mine = [r for r in caplog.records if r.name == "localization.filter"]
    assert [r.levelname for r in mine] == ["DEBUG", "DEBUG"]
    assert mine[1].getMessage().startswith("frame 1: ")
    printed = capsys.readouterr()
    assert printed.out == "" and printed.err == ""
