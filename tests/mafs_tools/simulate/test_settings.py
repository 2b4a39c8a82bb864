"""The settings root of ``mafs simulate``: one order of layers, the bare disagreement keys,
and the simulation it runs (recorded in simulation.json in the format it always had)."""

from __future__ import annotations

from dataclasses import fields

import pytest

from mafs_tools.config import Setting
from mafs_tools.errors import ConfigError
from mafs_tools.simulate.disagreement import preset
from mafs_tools.simulate.route import SimulationConfig
from mafs_tools.simulate.settings import (
    DISAGREEMENT_KEYS,
    SimulationSettings,
    simulation_settings,
)
from mafs_tools.simulate.trajectory import FlightPlan


def test_the_defaults_run_what_the_old_option_defaults_ran() -> None:
    """No option, no --set: the paper preset, 4 km at 10 m/s, 1 Hz, 200 m, seed 0 (the
    click defaults before the settings root), recorded exactly as before."""
    config = simulation_settings("paper").value.config("paper")
    assert config.to_json() == SimulationConfig().to_json()
    assert config.plan.frames == 401
    assert config.disagreement == preset("paper").value


def test_layers_preset_options_set_in_one_order() -> None:
    options = [
        Setting("plan.length_m", 600.0, "--length"),
        Setting("seed", 3, "--seed"),
        Setting("plan.rate_hz", 0.5, "--rate"),
    ]
    overrides = ["plan.length_m=200", "confusion_share=0.25", "frame_width_px=160"]
    configured = simulation_settings("hard", options, overrides)
    settings = configured.value
    assert (settings.plan.length_m, settings.plan.rate_hz, settings.seed) == (200.0, 0.5, 3)
    assert settings.frame_width_px == 160
    assert settings.disagreement.confusion_share == 0.25
    assert settings.disagreement.yaw_bias_deg == preset("hard").value.yaw_bias_deg == 4.0
    assert configured.sources["plan.length_m"] == "--set"  # --set beats the option
    assert configured.sources["plan.rate_hz"] == "--rate"
    assert configured.sources["seed"] == "--seed"
    assert configured.sources["disagreement.confusion_share"] == "--set"
    assert configured.sources["disagreement.yaw_bias_deg"] == "presets/hard.yaml"
    assert configured.sources["plan.speed_mps"] == "default"
    config = settings.config("hard")
    assert config.plan.frames == round(200 / 10 * 0.5) + 1 == 11
    assert config.to_json()["preset"] == "hard"
    assert config.frame_size[0] == 160


def test_a_bare_disagreement_key_and_its_full_spelling_are_one_key() -> None:
    bare = simulation_settings("paper", overrides=["yaw_noise_deg=2.5"])
    full = simulation_settings("paper", overrides=["disagreement.yaw_noise_deg=2.5"])
    assert bare == full
    later = ["disagreement.yaw_noise_deg=1", "yaw_noise_deg=3"]
    assert simulation_settings("paper", overrides=later).value.disagreement.yaw_noise_deg == 3.0


def test_no_setting_of_the_root_shadows_a_disagreement_key() -> None:
    """The bare-key rule is unambiguous: no top-level name is also a disagreement field."""
    assert not {f.name for f in fields(SimulationSettings)} & DISAGREEMENT_KEYS
    assert "confusion_share" in DISAGREEMENT_KEYS


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("plan.length_m=0.5", r"^--set: plan.length_m must be >= 1 m, got 0.5$"),
        ("plan.rate_hz=.nan", r"^--set: plan.rate_hz: expected a finite number"),
        ("plan.kind=zigzag", r"^--set: plan.kind: expected one of smooth, lawnmower, track"),
        ("plan.kidnap_frame=0", r"^--set: plan.kidnap_frame must be >= 1, got 0$"),
        ("frame_width_px=8", r"^--set: frame_width_px must be in \[16, 8192\] px, got 8$"),
        ("frame_format=gif", r"^--set: frame_format: expected one of jpg, png, got 'gif'$"),
        ("seed=-1", r"^--set: seed must be >= 0, got -1$"),
        ("plan.altitude_m=[300, 100]", r"FlightPlan.altitude_m must be a \(low, high\) range"),
        ("camera=nope", r"camera: unknown preset 'nope'; choose one of .*mavic3e-wide"),
        ("confusion_share=2", r"confusion_share must be in \[0, 1\), got 2"),
        ("plan.length=5", r"^--set: unknown setting 'plan.length'; valid keys: seed, plan.kind"),
    ],
)
def test_a_bad_value_is_refused_by_key(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        simulation_settings("paper", overrides=[override])


def test_a_flight_plan_built_in_code_checks_its_ranges() -> None:
    with pytest.raises(ConfigError, match=r"^FlightPlan.speed_mps must be >= 0.1 m/s, got 0.0$"):
        FlightPlan(speed_mps=0.0)
    assert FlightPlan(altitude_m=(150.0, 500.0)).altitude_range == (150.0, 500.0)
