"""``mafs simulate``'s flight options and ``--set`` go through the one settings path:
defaults < --preset < options < --set, and --show-config prints what runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from mafs_tools.cli.main import main
from mafs_tools.dataset import RouteDir
from mafs_tools.simulate.trajectory import FlightPlan

SIM = ["--frame-width", "64", "--margin", "5", "--quiet"]
"""A flight that fits the 70 m test map (``make_route``), in a few small frames."""


def _shown(capsys: pytest.CaptureFixture[str]) -> tuple[dict[str, object], dict[str, str]]:
    """The values and the sources of a --show-config output."""
    lines = capsys.readouterr().out.splitlines()
    sources = {line.split(":")[0]: line.rsplit("# ", 1)[1] for line in lines}
    return yaml.safe_load("\n".join(lines)), sources


def test_set_of_a_flight_key_changes_the_route_and_beats_the_option(
    make_route, tmp_path: Path
) -> None:
    site = make_route()
    out = tmp_path / "o"
    args = ["simulate", str(site / "map"), "--out", str(out), *SIM, "--length", "60"]
    assert main([*args, "--set", "plan.length_m=30", "--set", "plan.rate_hz=2"]) == 0
    route = RouteDir.open(out)
    assert len(route.frames) == FlightPlan(length_m=30, rate_hz=2).frames == 7
    assert np.allclose(np.diff(route.frames.time_s), 0.5)
    plan = json.loads((out / "simulation.json").read_text())["config"]["plan"]
    assert (plan["length_m"], plan["rate_hz"]) == (30.0, 2.0)
    other = tmp_path / "by-option"
    assert main(["simulate", str(site / "map"), "--out", str(other), *SIM, "--length", "30"]) == 0
    assert len(RouteDir.open(other).frames) == FlightPlan(length_m=30).frames == 4


def test_show_config_lists_every_key_with_its_source_and_stops(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = make_route()
    out = tmp_path / "o"
    args = ["simulate", str(site / "map"), "--out", str(out), "--preset", "hard"]
    extra = ["--length", "500", "--altitude", "150-300", "--seed", "5", "--camera", "mini"]
    sets = ["--set", "plan.length_m=700", "--set", "confusion_share=0.3", "--set", "seed=6"]
    assert main([*args, *extra, *sets, "--show-config"]) == 0
    values, sources = _shown(capsys)
    assert not out.exists()
    assert values["plan.length_m"] == 700.0 and sources["plan.length_m"] == "--set"
    assert (
        values["plan.altitude_m"] == [150.0, 300.0] and sources["plan.altitude_m"] == "--altitude"
    )
    assert values["seed"] == 6 and sources["seed"] == "--set"
    assert values["camera"] == "mini" and sources["camera"] == "--camera"
    assert values["disagreement.confusion_share"] == 0.3
    assert sources["disagreement.confusion_share"] == "--set"
    assert values["disagreement.yaw_bias_deg"] == 4.0
    assert sources["disagreement.yaw_bias_deg"] == "presets/hard.yaml"
    assert values["plan.speed_mps"] == 10.0 and sources["plan.speed_mps"] == "default"
    assert values["frame_width_px"] == 480 and sources["frame_width_px"] == "default"
    assert {"plan.lane_spacing_m", "plan.kidnap_frame", "frame_format", "plan.kind"} <= set(values)


def test_show_config_prints_the_length_of_the_given_track(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With --track the path is the recorded one: its length is what runs, and shown."""
    from mafs_tools.geo import local_offsets_m

    site = make_route()
    telemetry = site / "route" / "telemetry.csv"
    args = ["simulate", str(site / "map"), "--out", str(tmp_path / "o"), "--show-config"]
    assert main([*args, "--path", "track", "--track", str(telemetry)]) == 0
    values, sources = _shown(capsys)
    frames = RouteDir.open(site).frames
    east, north = local_offsets_m(
        lon=frames.lon, lat=frames.lat, lon0=float(frames.lon[0]), lat0=float(frames.lat[0])
    )
    length = float(np.hypot(np.diff(east), np.diff(north)).sum())
    assert values["plan.length_m"] == pytest.approx(length) != FlightPlan().length_m
    assert sources["plan.length_m"] == "default, resolved: the --track's length"
    assert values["plan.kind"] == "track" and sources["plan.kind"] == "--path"


@pytest.mark.parametrize(
    ("setting", "names"),
    [
        ("plan.length_m=0.5", ["--set", "plan.length_m", ">= 1 m"]),
        ("plan.kind=zigzag", ["--set", "plan.kind", "zigzag"]),
        ("plan.bogus=1", ["--set", "unknown setting 'plan.bogus'", "plan.length_m"]),
        ("frame_width_px=8", ["--set", "frame_width_px", "8192"]),
        ("camera=nope", ["camera", "nope", "mavic3e-wide"]),
        ("confusion_share=2", ["confusion_share", "[0, 1)"]),
        ("plan.altitude_m=[300, 100]", ["altitude_m", "low <= high"]),
        ("plan.speed_mps=fast", ["--set", "plan.speed_mps", "expected a number"]),
    ],
)
def test_a_bad_setting_exits_2_in_one_line(
    make_route, tmp_path: Path, refused, setting: str, names: list[str]
) -> None:
    site = make_route()
    out = tmp_path / "o"
    refused(["simulate", site / "map", "--out", out, *SIM, "--set", setting], [site], *names)
    assert not out.exists()
