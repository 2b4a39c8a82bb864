"""Shared fixtures: tiny synthetic route directories built in the test."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.camera import Camera
from mafs_tools.dataset import FrameTable, MapInfo, write_map_dir, write_telemetry_csv
from mafs_tools.dataset.atomic import atomic_write_image
from mafs_tools.dataset.camera_json import write_camera_json
from mafs_tools.dataset.frames import write_gps_txt
from mafs_tools.dataset.labels import write_label_png
from mafs_tools.geo import MapGeoref, Tile

REPO = Path(__file__).resolve().parents[1]
HELSINKI = REPO / "data" / "osm" / "Helsinki.osm.pbf"
TEST_TILE = Tile(296_446, 148_152, 19)
"""A zoom-19 tile in southern Finland (61.38 N, 23.56 E)."""

PACKAGE_LOGGERS = ("mafs_tools", "localization", "training", "annotations")


@pytest.fixture(autouse=True)
def _package_loggers_as_imported() -> None:
    """Each test starts with the package loggers as a library user finds them (no handler
    of their own, level unset, records propagate): a CLI call in a test or a fixture sets
    them up for its stderr (``setup_logging``: own handler, no propagation), which would
    hide later tests' records from ``caplog``."""
    for name in PACKAGE_LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers, logger.propagate = [], True
        logger.setLevel(logging.NOTSET)


def tiny_route(root: Path, frames: int = 5, seed: int = 0) -> Path:
    """Write a complete, valid route directory: 512x512 map, ``frames`` 64x36 PNG frames."""
    rng = np.random.default_rng(seed)
    georef = MapGeoref.from_tiles(TEST_TILE, Tile(TEST_TILE.x + 1, TEST_TILE.y + 1, 19))
    labels = np.zeros((georef.height, georef.width), dtype=np.uint8)
    labels[50:200, 60:180] = 1
    labels[:, 250:270] = 2
    labels[300:480, 300:480] = 3
    labels[400:, :100] = 6
    image = rng.integers(0, 255, (georef.height, georef.width, 3), dtype=np.uint8)
    write_map_dir(root / "map", MapInfo(georef), image=image, labels=labels)
    cols = np.linspace(150, 350, frames)
    rows = np.linspace(150, 350, frames)
    lon, lat = georef.pixel_to_lonlat(cols, rows)
    names = [f"{i:06d}.png" for i in range(frames)]
    table = FrameTable.build(
        frame=names,
        time_s=np.arange(frames) * 1.0,
        lat=lat,
        lon=lon,
        alt_m=np.full(frames, 120.0),
        yaw_deg=np.linspace(10, 50, frames),
        extra={"yaw_source": ["srt"] * frames},
    )
    route = root / "route"
    for _i, name in enumerate(names):
        atomic_write_image(route / name, rng.integers(0, 255, (36, 64, 3), dtype=np.uint8))
        write_label_png(route / "labels" / name, rng.integers(0, 7, (36, 64), dtype=np.uint8))
    write_telemetry_csv(route / "telemetry.csv", table)
    write_gps_txt(route / "gps.txt", table)
    write_camera_json(route / "camera.json", Camera("test cam", 3840, 2160, 73.7))
    return root


@pytest.fixture
def make_route(tmp_path: Path) -> Callable[..., Path]:
    """Factory: ``make_route(name="r", frames=5)`` writes a valid route under tmp_path."""

    def factory(name: str = "route", frames: int = 5, seed: int = 0) -> Path:
        return tiny_route(tmp_path / name, frames=frames, seed=seed)

    return factory


@pytest.fixture(scope="session")
def shared_route(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One :func:`tiny_route` (5 frames) for a whole session: tests that change it copy it."""
    return tiny_route(tmp_path_factory.mktemp("shared") / "route")


@pytest.fixture(scope="session")
def helsinki_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled Helsinki extract as a zoom-17 semantic map (0.59 m/px, 1.7k x 2.8k px)."""
    from mafs_tools.osm import OSM_ATTRIBUTION, rasterize, read_osm

    features = read_osm(HELSINKI)
    georef = MapGeoref.from_bounds_at_zoom(features.extent, 17)
    path = tmp_path_factory.mktemp("helsinki") / "map"
    info = MapInfo(georef, attribution=(OSM_ATTRIBUTION,))
    write_map_dir(path, info, labels=rasterize(features, georef))
    return path


@pytest.fixture(scope="session")
def paper_route(helsinki_map: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 40-frame simulated flight (paper preset, 200 m) over the Helsinki map."""
    from mafs_tools.cli.main import main

    out = tmp_path_factory.mktemp("routes") / "paper"
    args = ["simulate", str(helsinki_map), "--out", str(out), "--length", "400", "--quiet"]
    assert main([*args, "--frame-width", "320", "--seed", "11"]) == 0
    return out


@pytest.fixture(scope="session")
def clean_route(helsinki_map: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 200 m simulated flight (clean preset: masks equal the true views) over Helsinki."""
    from mafs_tools.cli.main import main

    out = tmp_path_factory.mktemp("clean") / "r"
    args = [
        "simulate",
        str(helsinki_map),
        "--out",
        str(out),
        "--preset",
        "clean",
        "--length",
        "200",
    ]
    assert main([*args, "--frame-width", "320", "--quiet", "--seed", "4"]) == 0
    return out


def input_hashes(paths: list[Path]) -> dict[str, str]:
    """sha256 of every file under ``paths`` (files or folders), keyed by path."""
    import hashlib

    hashes: dict[str, str] = {}
    for path in paths:
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for file in files:
            hashes[str(file)] = (
                hashlib.sha256(file.read_bytes()).hexdigest() if file.exists() else "missing"
            )
    return hashes


@pytest.fixture
def refused(capsys: pytest.CaptureFixture[str]) -> Callable[..., str]:
    """``refused(args, inputs, *names, code=2)``: run ``mafs ARGS`` in-process and assert it
    exits ``code`` with one error line (warnings aside) that contains every one of
    ``names``, leaving every file under ``inputs`` byte-identical. Returns the line."""
    from mafs_tools.cli.main import main

    def run(args: list[str], inputs: list[Path], *names: str, code: int = 2) -> str:
        before = input_hashes(inputs)
        result = main([str(a) for a in args])
        captured = capsys.readouterr()
        lines = [
            line
            for line in captured.err.splitlines()
            if line.strip() and not line.startswith("mafs: warning")
        ]
        assert result == code, captured.err
        assert len(lines) == 1, captured.err
        for name in names:
            assert str(name) in lines[0], lines[0]
        assert input_hashes(inputs) == before
        return lines[0]

    return run
