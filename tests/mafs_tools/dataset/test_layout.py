"""The folder layouts: one place for every name of a route, a map and a run, and writers
that publish last."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.camera import Camera
from mafs_tools.check import check_path
from mafs_tools.dataset import FrameTable, MapDir, MapInfo, RouteDir, write_map_dir
from mafs_tools.dataset import layout as layout_module
from mafs_tools.dataset.atomic import atomic_write_image
from mafs_tools.dataset.layout import MapLayout, RouteLayout, RunLayout, label_path_for
from mafs_tools.dataset.manifest import read_manifest
from mafs_tools.errors import DatasetError
from mafs_tools.geo import MapGeoref, Tile


def test_paths_of_a_route_directory(tmp_path: Path) -> None:
    layout = RouteLayout.at(tmp_path)
    assert layout.map_dir == tmp_path / "map"
    assert layout.route_dir == tmp_path / "route"
    assert layout.telemetry_csv == tmp_path / "route" / "telemetry.csv"
    assert layout.camera_json == tmp_path / "route" / "camera.json"
    assert layout.label_path("000003.jpg") == tmp_path / "route" / "labels" / "000003.png"
    assert layout.true_label_path("a.b.jpg") == tmp_path / "route" / "labels_true" / "a.b.png"
    assert RouteLayout.at(tmp_path, staging=True).route_dir == tmp_path / "route.partial"
    assert label_path_for(tmp_path, "x.JPG") == tmp_path / "x.png"


def test_staged_route_is_published_with_its_tables_and_manifest(tmp_path: Path) -> None:
    georef = MapGeoref.from_tiles(Tile(296_440, 148_150, 19), Tile(296_440, 148_150, 19))
    source_map = write_map_dir(
        tmp_path / "source-map",
        MapInfo(georef),
        image=np.full((256, 256, 3), 90, np.uint8),
        labels=np.zeros((256, 256), np.uint8),
    )
    lon, lat = georef.pixel_to_lonlat(np.array([100.0, 120.0]), np.array([100.0, 110.0]))
    table = FrameTable.build(
        frame=["000000.png", "000001.png"],
        time_s=[0.0, 1.0],
        lat=lat,
        lon=lon,
        alt_m=[50.0, 50.0],
        yaw_deg=[0.0, 10.0],
    )
    staging = RouteLayout.at(tmp_path / "out", staging=True)
    staging.route_dir.mkdir(parents=True)
    for name in table.frame:
        atomic_write_image(staging.frame_path(name), np.full((90, 160, 3), 128, np.uint8))
    staging.write_tables(table, Camera("test", 160, 90, 60.0))
    staging.link_map_files(source_map.path)
    assert not staging.final.route_dir.exists()
    manifest = staging.publish()

    assert not staging.route_dir.exists()
    route = RouteDir.open(tmp_path / "out")
    assert route.frames.frame == table.frame
    np.testing.assert_allclose(route.frames.lat, lat)
    assert route.camera == Camera("test", 160, 90, 60.0)
    listed = {entry.path for entry in read_manifest(manifest)}
    assert {"route/telemetry.csv", "route/gps.txt", "route/camera.json", "map/map.json"} <= listed
    report = check_path(tmp_path / "out")
    assert report.ok, [f.format() for f in report.findings]


def test_paths_of_a_map_and_a_run_folder(tmp_path: Path) -> None:
    route = RouteLayout.at(tmp_path)
    assert route.map == MapLayout(tmp_path / "map")
    assert route.simulation_json == tmp_path / "simulation.json"
    m = route.map
    assert (m.map_json, m.detail_txt) == (tmp_path / "map/map.json", tmp_path / "map/detail.txt")
    assert (m.image_png, m.image_tif) == (tmp_path / "map/img.png", tmp_path / "map/img.tif")
    assert (m.label_png, m.label_tif) == (tmp_path / "map/label.png", tmp_path / "map/label.tif")
    assert m.label_preview == tmp_path / "map/label_preview.png"
    run = RunLayout.at(tmp_path / "out")
    assert run.trajectory_csv == tmp_path / "out/trajectory.csv"
    assert [p.name for p in run.gis_files] == [
        "trajectory.geojson",
        "trajectory.gpx",
        "trajectory.kml",
    ]
    assert (run.scored_csv.name, run.metrics_json.name) == ("scored.csv", "metrics.json")
    assert (run.trajectory_png.name, run.error_png.name) == ("trajectory.png", "error.png")
    assert (run.snapshots.name, run.masks_dir.name) == ("particles.npz", "masks")
    assert run.done_file.name == "localize.yaml"


def test_a_map_is_written_and_read_through_its_layout(tmp_path: Path) -> None:
    georef = MapGeoref.from_tiles(Tile(296_440, 148_150, 19), Tile(296_440, 148_150, 19))
    layout = MapLayout.at(tmp_path / "map")
    assert not layout.is_map and layout.image() is None
    layout.path.mkdir()
    labels = (np.arange(256 * 256).reshape(256, 256) % 4).astype(np.uint8)
    layout.write(MapInfo(georef), image=np.full((256, 256, 3), 7, np.uint8), labels=labels)
    assert layout.is_map and layout.image() == layout.image_png
    assert sorted(p.name for p in layout.path.iterdir()) == [
        "detail.txt",
        "img.png",
        "label.png",
        "map.json",
    ]

    back = MapDir.open(layout.path)  # the reader: the same georef and labels back
    assert back.georef == georef and np.array_equal(back.read_labels(), labels)
    with pytest.raises(DatasetError, match="array of 10x10 for a 256x256 map"):
        layout.write(MapInfo(georef), labels=np.zeros((10, 10), np.uint8))


FOLDER_NAMES = {
    value
    for name, value in vars(layout_module).items()
    if name.isupper() and isinstance(value, str) and value not in ("", ".png", "masks")
}
"""Every name the layouts define (``masks`` aside: a training set has a ``masks/`` folder of
its own, ``annotations.dataset``)."""


def _spelt_paths(root: Path) -> list[str]:
    """``path:line 'name'`` of every ``x / "name"`` joining a layout name outside layout.py."""
    found = []
    for package in ("mafs_tools", "localization", "training", "annotations"):
        for path in sorted((root / package).rglob("*.py")):
            if path.name == "layout.py" and path.parent.name == "dataset":
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (
                    isinstance(node, ast.BinOp)
                    and isinstance(node.op, ast.Div)
                    and isinstance(node.right, ast.Constant)
                    and node.right.value in FOLDER_NAMES
                ):
                    where = path.relative_to(root).as_posix()
                    found.append(f"{where}:{node.lineno} {node.right.value!r}")
    return found


def test_no_module_spells_a_folder_name_outside_the_layouts() -> None:
    assert {"map.json", "label.png", "img.png", "trajectory.csv", "metrics.json"} <= FOLDER_NAMES
    assert _spelt_paths(Path(__file__).resolve().parents[3]) == []


def test_the_name_finder_finds_a_spelt_name(tmp_path: Path) -> None:
    (tmp_path / "localization").mkdir()
    (tmp_path / "localization" / "x.py").write_text('p = out / "metrics.json"\nq = out / "x"\n')
    assert _spelt_paths(tmp_path) == ["localization/x.py:1 'metrics.json'"]
