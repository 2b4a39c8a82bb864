"""Every named choice is spelt once: registries, configs and CLI choices agree."""

from __future__ import annotations

import click

from localization.likelihood import LIKELIHOODS
from localization.measurement.baselines import FEATURE_DETECTORS, INTENSITY_MODELS
from localization.names import (
    ADAPTIVE_SCHEMES,
    INIT_METHODS,
    LIKELIHOOD_NAMES,
    LIKELIHOOD_SCALE,
    METHODS,
    RESAMPLER_NAMES,
)
from localization.resampling import RESAMPLERS
from mafs_tools.cli.localize import localize


def test_registries_are_keyed_by_the_literal_names() -> None:
    assert tuple(RESAMPLERS) == RESAMPLER_NAMES
    assert set(LIKELIHOODS) == set(LIKELIHOOD_NAMES)
    assert tuple(LIKELIHOOD_SCALE) == METHODS
    baselines = {*INTENSITY_MODELS, *(m for m in FEATURE_DETECTORS if m in METHODS)}
    assert {"swa", *baselines} == set(METHODS)


def test_cli_choices_come_from_the_names() -> None:
    choices = {
        p.name: tuple(p.type.choices) for p in localize.params if isinstance(p.type, click.Choice)
    }
    assert choices == {
        "method": METHODS,
        "adaptive": ADAPTIVE_SCHEMES,
        "init_method": INIT_METHODS,
        "likelihood": LIKELIHOOD_NAMES,
        "resampler": RESAMPLER_NAMES,
    }
