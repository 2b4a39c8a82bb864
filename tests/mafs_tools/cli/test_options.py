"""Shared option parsers, through a real click command."""

from __future__ import annotations

import click
from click.testing import CliRunner

from mafs_tools.cli.options import comma_floats
from mafs_tools.geo import Pose


def _pose(lat: float, lon: float, alt_m: float, yaw_deg: float) -> Pose:
    return Pose(lat=lat, lon=lon, alt_m=alt_m, yaw_deg=yaw_deg)


@click.command()
@click.option("--prior", callback=comma_floats(("LAT", "LON", "ALT_M", "YAW_DEG"), _pose))
def command(prior: Pose | None) -> None:
    click.echo(repr(prior))


def test_values_are_handed_over_by_name() -> None:
    result = CliRunner().invoke(command, ["--prior", "60.5,24.25,120,370"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == repr(Pose(lat=60.5, lon=24.25, alt_m=120.0, yaw_deg=10.0))
    assert CliRunner().invoke(command, []).output.strip() == "None"


def test_bad_values_name_the_option_and_the_fields() -> None:
    for value, reason in (
        ("60.5,24.25,120", "expected 4 values LAT,LON,ALT_M,YAW_DEG, got 3"),
        ("60.5,east,120,0", "expected LAT,LON,ALT_M,YAW_DEG, got '60.5,east,120,0'"),
        ("95,24,120,0", "outside the globe"),
    ):
        result = CliRunner().invoke(command, ["--prior", value])
        assert result.exit_code == 2
        assert "--prior" in result.output and reason in result.output
