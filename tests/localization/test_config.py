"""The filter's settings: one frozen part per concern, each checking its own values."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from localization.config import (
    AltitudeConfig,
    FilterConfig,
    LikelihoodConfig,
    ModeConfig,
    MotionNoise,
    ResamplingConfig,
)
from localization.names import LIKELIHOOD_SCALE
from mafs_tools.errors import ConfigError


def test_the_barometer_noise_replaces_the_motion_models_altitude_noise() -> None:
    motion = MotionNoise(altitude_m=2.0, yaw_deg=3.0)
    assert FilterConfig(motion=motion).prediction_noise() == MotionNoise(
        altitude_m=1.0, yaw_deg=3.0
    )
    free = FilterConfig(motion=motion, altitude=AltitudeConfig(noise_m=None))
    assert free.prediction_noise() is motion


def test_an_unset_likelihood_scale_is_the_methods() -> None:
    config = FilterConfig()
    assert config.likelihood.scale is None
    assert config.with_likelihood_scale("ncc").likelihood.scale == LIKELIHOOD_SCALE["ncc"]
    mine = FilterConfig(likelihood=LikelihoodConfig(scale=0.7))
    assert mine.with_likelihood_scale("ncc").likelihood.scale == 0.7


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: AltitudeConfig(range_m=(0.0, 100.0)), "altitude.range_m must satisfy"),
        (lambda: LikelihoodConfig(function="cubic"), "unknown likelihood 'cubic'"),  # type: ignore[arg-type]
        (lambda: ResamplingConfig(scheme="lucky"), "unknown resampler 'lucky'"),  # type: ignore[arg-type]
        (lambda: FilterConfig(particles=9), "the filter needs at least 10 particles"),
        (lambda: ModeConfig(converge_frames=0), "converge_frames"),
    ],
)
def test_each_part_checks_its_values(make: Callable[[], object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        make()
