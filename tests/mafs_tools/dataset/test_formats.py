from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.camera import Camera
from mafs_tools.dataset import (
    FrameTable,
    MapInfo,
    RouteDir,
    read_camera_json,
    read_detail_txt,
    read_gps_txt,
    read_label_png,
    read_map_json,
    read_telemetry_csv,
    write_camera_json,
    write_detail_txt,
    write_gps_txt,
    write_label_png,
    write_map_json,
    write_telemetry_csv,
)
from mafs_tools.dataset.atomic import atomic_write_bytes
from mafs_tools.dataset.labels import label_values_outside, present_values
from mafs_tools.errors import DatasetError, MissingFileError
from mafs_tools.geo import Bounds, MapGeoref


def _table(n: int = 4) -> FrameTable:
    return FrameTable.build(
        frame=[f"{i:06d}.jpg" for i in range(n)],
        time_s=np.arange(n) * 0.5,
        lat=np.linspace(60.17, 60.171, n),
        lon=np.linspace(24.94, 24.941, n),
        alt_m=np.full(n, 200.0),
        yaw_deg=[0.0, 90.5, 359.9, 12.25][:n],
        extra={"speed_mps": np.arange(n) * 1.5, "yaw_source": ["srt", "srt", "track", "track"][:n]},
    )


def test_telemetry_csv_round_trip(tmp_path: Path) -> None:
    table = _table()
    write_telemetry_csv(tmp_path / "telemetry.csv", table)
    header = (tmp_path / "telemetry.csv").read_text().splitlines()[0]
    assert header == "frame,time_s,lat,lon,alt_m,yaw_deg,speed_mps,yaw_source"
    back = read_telemetry_csv(tmp_path / "telemetry.csv")
    assert back.frame == table.frame
    np.testing.assert_allclose(back.lat, table.lat, atol=1e-9)
    np.testing.assert_allclose(back.yaw_deg, table.yaw_deg)
    np.testing.assert_allclose(back.extra["speed_mps"], table.extra["speed_mps"])
    assert list(back.extra["yaw_source"]) == ["srt", "srt", "track", "track"]
    assert back.pose(1).yaw_deg == pytest.approx(90.5)


def test_telemetry_csv_reports_the_line(tmp_path: Path) -> None:
    path = tmp_path / "telemetry.csv"
    path.write_text(
        "frame,time_s,lat,lon,alt_m,yaw_deg\na.jpg,0,60,24,100,10\nb.jpg,x,60,24,100,10\n"
    )
    with pytest.raises(DatasetError, match=r"telemetry.csv:3: time_s is not a number"):
        read_telemetry_csv(path)
    path.write_text("frame,lat,lon\n")
    with pytest.raises(DatasetError, match="header must start with"):
        read_telemetry_csv(path)


def test_gps_txt_is_longitude_first(tmp_path: Path) -> None:
    table = _table()
    write_gps_txt(tmp_path / "gps.txt", table)
    first = (tmp_path / "gps.txt").read_text().splitlines()[0].split()
    assert float(first[1]) == pytest.approx(24.94)  # longitude
    back = read_gps_txt(tmp_path / "gps.txt")
    np.testing.assert_allclose(back.lat, table.lat, atol=1e-9)
    np.testing.assert_allclose(back.lon, table.lon, atol=1e-9)
    (tmp_path / "bad.txt").write_text("a.png 1 2 3\n")
    with pytest.raises(DatasetError, match=r"bad.txt:1: expected"):
        read_gps_txt(tmp_path / "bad.txt")


def test_map_json_round_trip_keeps_unknown_fields(tmp_path: Path) -> None:
    georef = MapGeoref(7615, 5258, Bounds(120.3301, 30.3002, 120.3506, 30.3179), zoom=19)
    info = MapInfo(
        georef, attribution=("© OpenStreetMap contributors (ODbL)",), extra={"source": "x"}
    )
    write_map_json(tmp_path / "map.json", info)
    obj = json.loads((tmp_path / "map.json").read_text())
    assert obj["meters_per_pixel"] == pytest.approx(0.2583, rel=0.01)
    back = read_map_json(tmp_path / "map.json")
    assert back.georef == georef
    assert back.attribution == info.attribution
    assert back.extra == {"source": "x"}
    obj["meters_per_pixel"] = 1.0
    (tmp_path / "map.json").write_text(json.dumps(obj))
    with pytest.raises(DatasetError, match=r"meters_per_pixel 1\.0 disagrees"):
        read_map_json(tmp_path / "map.json")


def test_detail_txt_round_trip_and_errors(tmp_path: Path) -> None:
    georef = MapGeoref(1000, 800, Bounds(120.33, 30.30, 120.35, 30.31))
    write_detail_txt(tmp_path / "detail.txt", georef)
    detail = read_detail_txt(tmp_path / "detail.txt")
    assert detail.bounds == georef.bounds
    assert detail.map_pixels_per_m == pytest.approx(1 / georef.meters_per_pixel, rel=1e-5)
    assert detail.height_to_pix is not None and detail.height_to_pix < detail.map_pixels_per_m
    (tmp_path / "detail.txt").write_text("longitude_min 120.33\nlatitude_min abc\n")
    with pytest.raises(DatasetError, match="missing longitude_max"):
        read_detail_txt(tmp_path / "detail.txt")


def test_camera_json_round_trip(tmp_path: Path) -> None:
    cam = Camera("DJI Mavic 3E wide", 3840, 2160, 73.0)
    write_camera_json(tmp_path / "camera.json", cam)
    assert read_camera_json(tmp_path / "camera.json") == cam
    (tmp_path / "camera.json").write_text('{"width": 10, "height": 10}')
    with pytest.raises(DatasetError, match="missing field 'hfov_deg'"):
        read_camera_json(tmp_path / "camera.json")


def test_label_png_round_trip_and_schema(tmp_path: Path) -> None:
    labels = np.array([[0, 1, 2], [3, 6, 255]], dtype=np.uint8)
    write_label_png(tmp_path / "l.png", labels)
    np.testing.assert_array_equal(read_label_png(tmp_path / "l.png", "mafs-sat"), labels)
    write_label_png(tmp_path / "bad.png", np.array([[5, 9]], dtype=np.uint8))
    with pytest.raises(DatasetError, match=r"values \[5, 9\] are not mafs-sat"):
        read_label_png(tmp_path / "bad.png", "mafs-sat")


def test_present_values_counts_in_strips_like_one_pass() -> None:
    rng = np.random.default_rng(0)
    labels = np.zeros((3000, 3000), dtype=np.uint8)  # 9 M values: two strips
    labels[0, 0], labels[-1, -1] = 7, 200  # only in the first and in the last strip
    labels[1500, rng.integers(0, 3000, 50)] = 3
    assert present_values(labels).tolist() == [0, 3, 7, 200] == np.unique(labels).tolist()
    assert label_values_outside(labels, "mafs-sat") == [7, 200]


def test_atomic_write_leaves_no_partial_file(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    atomic_write_bytes(target, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_route_dir_opens_generated_and_legacy(make_route, tmp_path: Path) -> None:
    root = make_route()
    route = RouteDir.open(root)
    assert len(route.frames) == 5
    assert route.camera is not None and route.camera.hfov_deg == pytest.approx(73.7)
    assert route.read_frame(0).shape == (36, 64, 3)
    assert route.read_frame_labels(0).shape == (36, 64)
    assert route.map.read_labels().shape == (512, 512)
    # The public MAFS release: only detail.txt and gps.txt.
    (root / "map" / "map.json").unlink()
    (root / "route" / "telemetry.csv").unlink()
    (root / "route" / "camera.json").unlink()
    legacy = RouteDir.open(root)
    assert legacy.map.legacy and legacy.map.georef.crs == "EPSG:4326"
    assert legacy.camera is None
    np.testing.assert_allclose(legacy.frames.lat, route.frames.lat, atol=1e-8)
    with pytest.raises(DatasetError, match="not a route directory"):
        RouteDir.open(tmp_path)
    with pytest.raises(MissingFileError):
        RouteDir.open(root).map.open(tmp_path / "nowhere")
