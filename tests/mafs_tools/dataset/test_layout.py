"""The route layout: one place for every name, and a writer that publishes last."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mafs_tools.camera import Camera
from mafs_tools.check import check_path
from mafs_tools.dataset import FrameTable, MapInfo, RouteDir, write_map_dir
from mafs_tools.dataset.atomic import atomic_write_image
from mafs_tools.dataset.layout import RouteLayout, label_path_for
from mafs_tools.dataset.manifest import read_manifest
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
