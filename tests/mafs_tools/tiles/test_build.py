from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from tileserver import TOP_LEFT, cut_tiles, inner_bbox, serve, source_image

from mafs_tools.cli.main import main
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.dataset.labels import decode_image
from mafs_tools.geo import Tile, local_offsets_m
from mafs_tools.tiles.build import box_around, route_coverage
from mafs_tools.tiles.geotiff import georefs_agree, read_geotiff_georef, read_geotiff_pixels

FAST = ["--backoff", "0.01", "--retry-after-max", "1", "--timeout", "5", "--quiet"]


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--bbox", "24.95,60.16,24.94,60.17"], ["--bbox", "west < east"]),
        (["--bbox", "24.94,60.16,24.94,60.17"], ["--bbox", "west < east"]),
        (["--bbox", "24.94,85.2,24.95,85.3"], ["Web Mercator"]),
        (["--center", "89.0,10.0", "--size", "500m"], ["Web Mercator"]),
        (["--bbox", "1,2,3"], ["--bbox", "WEST,SOUTH,EAST,NORTH"]),
        (["--bbox", "24.94,60.16,24.95,60.17", "--zoom", "23"], ["--zoom 23", "0..22"]),
        (["--bbox", "24.94,60.16,24.95,60.17", "--zoom", "-1"], ["--zoom -1", "0..22"]),
        (["--center", "60.1,24.9", "--size", "big"], ["--size"]),
    ],
)
def test_bad_boxes_and_zooms_are_one_line_errors(
    tmp_path: Path, tile_folder: Path, capsys: pytest.CaptureFixture[str], args: list[str],
    needles: list[str],
) -> None:  # fmt: skip
    out = tmp_path / "out" / "map"
    assert main(["tiles", *args, "--source", str(tile_folder), "--out", str(out), "--quiet"]) == 2
    _one_line_error(capsys, *needles)
    assert not (tmp_path / "out").exists()


def test_a_source_of_no_known_kind_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    (tmp_path / "tiles.zip").write_bytes(b"PK\x03\x04 not tiles")
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "readme.txt").write_text("no zoom folders")
    for source in ("ftp://tiles.example/{z}/{x}/{y}.png", str(tmp_path / "tiles.zip"),
                   str(tmp_path / "plain"), str(tmp_path / "nothing-here"), "{z}/{x}/{y}"):  # fmt: skip
        out = tmp_path / "map"
        args = ["tiles", "--bbox", inner_bbox(), "--source", source, "--out", str(out)]
        assert main(args) == 2
        _one_line_error(capsys, "--source")
        assert not out.exists()


def test_a_route_without_telemetry_is_a_one_line_error(make_route, tmp_path: Path, capsys) -> None:
    root = make_route()
    (root / "route" / "telemetry.csv").unlink()
    (root / "route" / "gps.txt").unlink()
    out = tmp_path / "new-map"
    args = ["tiles", "--route", str(root), "--source", str(tmp_path), "--out", str(out)]
    assert main(args) == 2
    _one_line_error(capsys, "telemetry.csv", "not found")
    assert not out.exists()


def test_an_existing_map_is_not_replaced_without_force(
    tile_folder: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "map"
    args = [
        "tiles",
        "--bbox",
        inner_bbox(),
        "--source",
        str(tile_folder),
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    (out / "label.png").write_bytes(b"stale")
    before = (out / "img.png").stat().st_mtime_ns
    assert main(args) == 2
    _one_line_error(capsys, "--force")
    assert (out / "img.png").stat().st_mtime_ns == before
    assert main([*args, "--force"]) == 0
    assert (out / "img.png").stat().st_mtime_ns != before
    assert (out / "label.png").read_bytes() == b"stale"  # same grid: it still fits, kept


def test_center_and_size_give_a_box_of_that_size() -> None:
    bounds = box_around(60.17, 24.94, 2000.0, 1000.0)
    east, north = local_offsets_m(
        lon=bounds.east, lat=bounds.north, lon0=bounds.west, lat0=bounds.south
    )
    assert float(east) == pytest.approx(2000.0, rel=1e-3)
    assert float(north) == pytest.approx(1000.0, rel=1e-3)


def test_route_coverage_holds_every_footprint(make_route) -> None:
    from mafs_tools.camera import Camera
    from mafs_tools.dataset import read_camera_json

    root = make_route()
    route = RouteDir.open(root)
    bounds = route_coverage(root)
    camera = read_camera_json(root / "route" / "camera.json")
    assert isinstance(camera, Camera)
    width_m, height_m = camera.footprint_m(float(route.frames.alt_m.max()))
    radius = 0.5 * math.hypot(float(width_m), float(height_m))
    for lat, lon in zip(route.frames.lat, route.frames.lon, strict=True):
        for de, dn in ((radius, 0), (-radius, 0), (0, radius), (0, -radius)):
            east, north = local_offsets_m(lon=bounds.east, lat=bounds.north, lon0=lon, lat0=lat)
            west, south = local_offsets_m(lon=bounds.west, lat=bounds.south, lon0=lon, lat0=lat)
            assert float(west) <= min(de, 0) + 1e-3 and float(east) >= max(de, 0) - 1e-3
            assert float(south) <= min(dn, 0) + 1e-3 and float(north) >= max(dn, 0) - 1e-3
    tight = route_coverage(root, margin_m=10.0)
    assert tight.east - tight.west < bounds.east - bounds.west


def _export_tiny_unet(tmp_path: Path) -> Path:
    """A randomly initialised U-Net checkpoint in the trainer's layout, exported to ONNX by
    ``mafs export``."""
    import torch

    from training.config import TrainConfig
    from training.models import UNetVGG16

    torch.manual_seed(0)
    config = TrainConfig(model="unet", input_size=64, schema="mafs-sat")
    checkpoint = tmp_path / "run" / "best.pt"
    checkpoint.parent.mkdir()
    torch.save({"config": asdict(config), "model": UNetVGG16(7).state_dict()}, checkpoint)
    assert main(["export", str(checkpoint), "--format", "onnx"]) == 0
    return checkpoint.with_suffix(".onnx")


@pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")
def test_tiles_segment_localize_chain_on_a_tile_built_map(
    make_route: Callable[..., Path], tmp_path: Path
) -> None:
    root = make_route(frames=5)
    shutil.rmtree(root / "map")
    # A zoom-17 server around the route (4 x 4 tiles from one north-west of it).
    z17 = Tile(TOP_LEFT.x // 4 - 1, TOP_LEFT.y // 4 - 1, 17)
    with serve(cut_tiles(source_image(seed=3), z17)) as server:
        args = ["tiles", "--route", str(root), "--zoom", "17", "--source", server.template,
                "--margin", "40", "--out", str(root / "map"), "--cache", str(tmp_path / "cache"),
                *FAST]  # fmt: skip
        assert main(args) == 0
    map_dir = MapDir.open(root / "map")
    assert map_dir.georef.zoom == 17 and 150 < map_dir.georef.width < 250
    model = _export_tiny_unet(tmp_path)
    assert main(["segment", str(model), str(root / "map"), "--batch", "16"]) == 0
    labels = MapDir.open(root / "map").read_labels()
    assert labels.shape == (map_dir.georef.height, map_dir.georef.width)
    assert np.array_equal(read_geotiff_pixels(root / "map" / "label.tif"), labels)
    assert georefs_agree(read_geotiff_georef(root / "map" / "label.tif"), map_dir.georef) is None
    assert main(["check", str(root)]) == 0
    out = tmp_path / "swa"
    assert main(["localize", str(root), "--masks", "--particles", "200", "--min-particles",
                 "100", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    with (out / "trajectory.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 5 and all(np.isfinite(float(r["lat"])) for r in rows)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 5 and metrics["method"] == "swa"  # scored after the run
    assert decode_image(root / "map" / "img.png").shape[:2] == labels.shape
