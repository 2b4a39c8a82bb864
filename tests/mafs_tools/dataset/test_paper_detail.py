"""``detail.txt`` as the paper's code reads it: the window its ``height_to_pix`` gives must
cover the ground of the UAV frame's centre crop (docs/dataset-format.md, section "detail.txt
as the paper's code uses it")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.camera import Camera, camera_preset
from mafs_tools.check import check_route
from mafs_tools.dataset import (
    MapDir,
    MapInfo,
    RouteDir,
    read_detail_txt,
    write_map_dir,
    write_route_detail,
)
from mafs_tools.dataset.labels import image_size
from mafs_tools.dataset.mapmeta import PAPER_DETAIL_KEYS, paper_height_to_pix
from mafs_tools.errors import DatasetError, MissingFileError
from mafs_tools.geo import Bounds, MapGeoref

CAM_VIEW = 2.0
"""The paper code's fixed camera-view factor (from the spec)."""


def paper_style_read(path: Path) -> dict[str, float]:
    """Read ``detail.txt`` the way the spec says the paper's code does: each key is looked
    for as a substring of each line (first key in the list that a line contains wins) and
    the rest of the line after the key is the number."""
    found: dict[str, float] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        for key in PAPER_DETAIL_KEYS:
            if key in line:
                found[key] = float(line[line.find(key) + len(key) :])
                break
    return found


def centre_crop_ground_m(frame_w: int, frame_h: int, hfov_deg: float, alt_m: float) -> float:
    """Side in ground metres of the paper code's centre crop of a frame: half-side
    ``min(H, W) // (2 * 1.414)`` frame pixels, each ``2 alt tan(hfov/2) / W`` metres."""
    half = min(frame_w, frame_h) // (2 * 1.414)
    return 2 * half * 2 * alt_m * math.tan(math.radians(hfov_deg) / 2) / frame_w


def map_window_ground_m(alt_m: float, height_to_pix: float, meters_per_pixel: float) -> float:
    """Side in ground metres of the paper code's map window: half-side
    ``round(alt * cam_view * height_to_pix / 2)`` map pixels."""
    half = round(alt_m * CAM_VIEW * height_to_pix / 2)
    return 2 * half * meters_per_pixel


def test_simulated_route_window_covers_the_centre_crop(paper_route: Path) -> None:
    values = paper_style_read(paper_route / "map" / "detail.txt")
    route = RouteDir.open(paper_route)
    camera = json.loads((paper_route / "route" / "camera.json").read_text())
    mpp = json.loads((paper_route / "map" / "map.json").read_text())["meters_per_pixel"]
    b = route.map.georef.bounds
    extent = (
        values["longitude_min"],
        values["latitude_min"],
        values["longitude_max"],
        values["latitude_max"],
    )
    assert extent == pytest.approx((b.west, b.south, b.east, b.north), abs=1e-8)
    assert values["bei"] == 1 and values["jw_to_pix_x"] == route.map.georef.width
    ratios = []
    for i in range(len(route.frames)):
        width, height = image_size(route.frame_path(i))
        alt = float(route.frames.alt_m[i])
        crop = centre_crop_ground_m(width, height, camera["hfov_deg"], alt)
        ratios.append(map_window_ground_m(alt, values["height_to_pix"], mpp) / crop)
    assert len(ratios) >= 30
    assert np.all(np.abs(np.asarray(ratios) - 1) < 0.02), (min(ratios), max(ratios))
    # The old value (map pixels per metre) makes the window several times too large.
    detail = read_detail_txt(paper_route / "map" / "detail.txt")
    assert detail.map_pixels_per_m == pytest.approx(1 / mpp, rel=1e-4)
    alt = float(route.frames.alt_m[0])
    width, height = image_size(route.frame_path(0))
    old = map_window_ground_m(alt, detail.map_pixels_per_m, mpp)
    assert old / centre_crop_ground_m(width, height, camera["hfov_deg"], alt) > 2.5


def test_formula_matches_the_spec_example() -> None:
    """480x270 frames, hfov 73 deg, 0.297 m/px: the right value is about 1.0 (spec)."""
    value = paper_height_to_pix(Camera("x", 3840, 2160, 73.0), (480, 270), 0.297)
    assert value == pytest.approx(0.99, abs=0.01)
    portrait = paper_height_to_pix(Camera("x", 2160, 3840, 73.0), (270, 480), 0.297)
    assert portrait == pytest.approx(math.tan(math.radians(36.5)) / math.sqrt(2) / 0.297)
    with pytest.raises(DatasetError, match="frame size"):
        paper_height_to_pix(Camera("x", 3840, 2160, 73.0), (0, 270), 0.297)


def test_map_without_route_says_which_camera_it_assumes(tmp_path: Path) -> None:
    georef = MapGeoref(1000, 800, Bounds(120.33, 30.30, 120.35, 30.31))
    write_map_dir(tmp_path / "map", MapInfo(georef), labels=np.zeros((800, 1000), np.uint8))
    path = tmp_path / "map" / "detail.txt"
    text = path.read_text()
    lines = text.splitlines()
    assert [line.split()[0] for line in lines[:8]] == [
        "longitude_min", "longitude_max", "latitude_min", "latitude_max",
        "height_to_pix", "jw_to_pix_x", "jw_to_pix_y", "bei",
    ]  # fmt: skip
    assert any(line.startswith("# line 5 assumes a camera") for line in lines)
    assumed = camera_preset("mavic3e-wide")
    detail = read_detail_txt(path)
    assert detail.height_to_pix == pytest.approx(
        paper_height_to_pix(assumed, (assumed.width, assumed.height), georef.meters_per_pixel),
        rel=1e-5,
    )
    assert detail.map_pixels_per_m == pytest.approx(1 / georef.meters_per_pixel, rel=1e-5)
    # The lines the paper's code does not know contain none of its keys as a substring.
    for line in lines[8:]:
        assert not any(key in line for key in PAPER_DETAIL_KEYS), line
    assert paper_style_read(path)["height_to_pix"] == pytest.approx(detail.height_to_pix)


def test_public_release_detail_txt_stays_extent_based(tmp_path: Path) -> None:
    """A public-release ``detail.txt`` (its own height_to_pix, no map_pixels_per_m)."""
    (tmp_path / "map").mkdir()
    (tmp_path / "map" / "detail.txt").write_text(
        "longitude_min 120.33\nlongitude_max 120.35\nlatitude_min 30.30\nlatitude_max 30.31\n"
        "height_to_pix 0.95\njw_to_pix_x 1000\njw_to_pix_y 800\nbei 1\n"
    )
    from mafs_tools.dataset.labels import write_label_png

    write_label_png(tmp_path / "map" / "label.png", np.zeros((800, 1000), np.uint8))
    map_dir = MapDir.open(tmp_path / "map")
    assert map_dir.legacy
    assert map_dir.georef.bounds == Bounds(120.33, 30.30, 120.35, 30.31)
    assert map_dir.georef.crs == "EPSG:4326"
    detail = read_detail_txt(tmp_path / "map" / "detail.txt")
    assert detail.height_to_pix == 0.95 and detail.map_pixels_per_m is None


def test_check_accepts_both_forms_and_flags_a_stale_value(make_route) -> None:
    root = make_route()
    assert not [f for f in check_route(root).findings if "detail.txt" in f.path]
    detail = root / "map" / "detail.txt"
    georef = MapDir.open(root / "map").georef
    lines = detail.read_text().splitlines()
    lines[4] = f"height_to_pix {1 / georef.meters_per_pixel:.6f}"  # what mafs used to write
    detail.write_text("\n".join(lines) + "\n")
    warnings = [f for f in check_route(root).findings if f.path == str(detail)]
    assert len(warnings) == 1 and warnings[0].severity == "warning"
    assert "not the paper code's window scale" in warnings[0].message
    write_route_detail(root)
    assert not [f for f in check_route(root).findings if f.path == str(detail)]
    expected = paper_height_to_pix(
        Camera("test cam", 3840, 2160, 73.7), (64, 36), georef.meters_per_pixel
    )
    assert read_detail_txt(detail).height_to_pix == pytest.approx(expected, rel=1e-5)


def test_route_detail_needs_camera_json(make_route) -> None:
    root = make_route()
    (root / "route" / "camera.json").unlink()
    with pytest.raises(MissingFileError, match=r"camera\.json"):
        write_route_detail(root)
