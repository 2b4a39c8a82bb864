"""Real imagery end to end: six Seneca survey photos (tests/data/seneca) made into a route
with ``mafs extract``, the orthomosaic crop into an imagery-only map with ``mafs tiles
--from-geotiff``, and the RGB methods localising on it; scored against the registered
image centres, not the GPS."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from localization.scored import horizontal_errors_m
from mafs_tools.cli.main import main

DATA = Path(__file__).resolve().parents[1] / "data" / "seneca"


@pytest.fixture(scope="module")
def seneca_route(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("seneca")
    assert (
        main(["tiles", "--from-geotiff", str(DATA / "map_crop.tif"), "--out", str(root / "map")])
        == 0
    )
    args = ["extract", str(DATA / "images"), "--ground-alt", "220.6", "--map", str(root / "map")]
    assert main([*args, "--out", str(root / "route"), "--quiet"]) == 0
    assert not (root / "route" / "map" / "label.png").exists()
    return root / "route"


def _first_photo_prior(route: Path) -> str:
    with (route / "route" / "telemetry.csv").open(encoding="utf-8") as handle:
        row = next(csv.DictReader(handle))
    return f"{row['lat']},{row['lon']},{row['alt_m']},{row['yaw_deg']}"


def _errors_against_registration(run: Path) -> np.ndarray:
    with (DATA / "telemetry.csv").open(encoding="utf-8") as handle:
        truth = {r["frame"]: r for r in csv.DictReader(handle) if r["visual_ok"] == "1"}
    with (run / "trajectory.csv").open(encoding="utf-8") as handle:
        track = {r["frame"]: r for r in csv.DictReader(handle)}
    names = sorted(truth)
    assert set(names) <= set(track)

    def column(rows: dict, key: str) -> np.ndarray:
        return np.array([float(rows[n][key]) for n in names])

    return horizontal_errors_m(
        lat=column(track, "lat"), lon=column(track, "lon"),
        true_lat=column(truth, "lat_visual"), true_lon=column(truth, "lon_visual"),
    )  # fmt: skip


def test_ncc_tracks_real_photos_on_their_orthomosaic(seneca_route: Path, tmp_path: Path):
    out = tmp_path / "ncc"
    args = ["localize", str(seneca_route), "--method", "ncc", "--init", "prior"]
    args += ["--prior", _first_photo_prior(seneca_route), "--particles", "500"]
    assert main([*args, "--altitude-range", "40-90", "--out", str(out), "--quiet"]) == 0
    errors = _errors_against_registration(out)
    assert len(errors) == 5
    assert float(np.median(errors)) <= 10.0
    assert (out / "trajectory.png").is_file()


@pytest.mark.parametrize("method", ["mi", "hist", "orb"])
def test_every_rgb_method_runs_on_an_imagery_only_map(seneca_route: Path, tmp_path: Path, method):
    out = tmp_path / method
    args = ["localize", str(seneca_route), "--method", method, "--init", "prior", "--quiet"]
    args += ["--prior", _first_photo_prior(seneca_route), "--particles", "200", "--max-frames", "2"]
    assert main([*args, "--altitude-range", "40-90", "--out", str(out)]) == 0
    with (out / "trajectory.csv").open(encoding="utf-8") as handle:
        assert len(list(csv.DictReader(handle))) == 2


def test_swa_says_it_needs_the_semantic_map(seneca_route: Path, tmp_path: Path, capsys):
    args = ["localize", str(seneca_route), "--masks", "--out", str(tmp_path / "swa")]
    code = main(args)
    message = capsys.readouterr().err.strip()
    assert code == 2
    assert "label.png" in message and "--method ncc" in message, message
