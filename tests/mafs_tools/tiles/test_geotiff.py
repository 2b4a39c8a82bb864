from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from pyproj import Transformer
from rasterio.features import rasterize

from mafs_tools.cli.main import main
from mafs_tools.dataset import MapDir
from mafs_tools.dataset.labels import decode_image
from mafs_tools.geo import Bounds, MapGeoref, offsets_to_lonlat
from mafs_tools.tiles.geotiff import (
    Corners,
    georefs_agree,
    map_transform,
    place_by_corners,
    read_geotiff_georef,
    read_geotiff_pixels,
    reproject_to_mercator,
    write_geotiff,
)

DATA = Path(__file__).resolve().parents[2] / "data"
SOLARIS = DATA / "solaris"
WILDNAV = DATA / "wildnav"

pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")


def test_geotiff_round_trip_keeps_pixels_and_georeference(tmp_path: Path) -> None:
    georef = MapGeoref.from_bounds_at_zoom(Bounds(24.93, 60.16, 24.935, 60.163), 18)
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (georef.height, georef.width, 3), dtype=np.uint8)
    path = write_geotiff(tmp_path / "img.tif", image, georef)
    assert np.array_equal(read_geotiff_pixels(path), image)
    back = read_geotiff_georef(path)
    assert georefs_agree(back, georef, tolerance_px=1e-6) is None
    with rasterio.open(path) as dataset:
        assert dataset.crs.to_epsg() == 3857
        assert dataset.profile["tiled"] and dataset.compression.name == "deflate"
        assert dataset.block_shapes[0] == (256, 256)
        # The transform puts pixel (0, 0)'s outer corner on the map's north-west corner.
        x, y = dataset.transform @ (georef.width, georef.height)
    lon, lat = MapGeoref(georef.width, georef.height, georef.bounds).pixel_to_lonlat(
        georef.width, georef.height
    )
    assert (x, y) == pytest.approx(tuple(map_transform(georef) @ (georef.width, georef.height)))
    assert float(lon) == pytest.approx(georef.bounds.east, abs=1e-9)
    assert float(lat) == pytest.approx(georef.bounds.south, abs=1e-9)
    cog = write_geotiff(tmp_path / "cog.tif", image, georef, cog=True)
    with rasterio.open(cog) as dataset:
        assert dataset.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert dataset.overviews(1)
    assert np.array_equal(read_geotiff_pixels(cog), image)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cog.tif", "img.tif"]


def _building_polygons_on(georef: MapGeoref) -> np.ndarray:
    """The solaris building polygons (UTM 16N) rasterised onto a map grid via lon/lat."""
    features = json.loads((SOLARIS / "geotiff_labels.geojson").read_text())["features"]
    to_lonlat = Transformer.from_crs("EPSG:32616", "EPSG:4326", always_xy=True)
    shapes = []
    for feature in features:
        assert feature["geometry"]["type"] == "Polygon"
        rings = []
        for ring in feature["geometry"]["coordinates"]:
            xy = np.asarray(ring)[:, :2]
            lon, lat = to_lonlat.transform(xy[:, 0], xy[:, 1])
            col, row = georef.lonlat_to_pixel(lon=lon, lat=lat)
            rings.append(np.stack([col, row], axis=1).tolist())
        shapes.append(({"type": "Polygon", "coordinates": rings}, 1))
    # Geometry in map pixel coordinates, so the identity transform applies.
    return rasterize(shapes, out_shape=(georef.height, georef.width), dtype="uint8") > 0


def _utm_footprint_mask(path: Path) -> Path:
    """The building polygons burnt into the pixel grid of sample_geotiff.tif (UTM 16N).

    (The shipped ``sample_fp_mask.tif`` is not the mask of these polygons: IoU 0.04 on its
    own grid; see tests/data/solaris/README.md.)
    """
    features = json.loads((SOLARIS / "geotiff_labels.geojson").read_text())["features"]
    with rasterio.open(SOLARIS / "sample_geotiff.tif") as source:
        profile = {**source.profile, "dtype": "uint8", "nodata": None}
        shape, transform = (source.height, source.width), source.transform
    burnt = rasterize(
        [(f["geometry"], 255) for f in features], out_shape=shape, transform=transform
    )
    with rasterio.open(path, "w", **profile) as out:
        out.write(burnt.astype(np.uint8), 1)
    return path


def _within_one_pixel(a: np.ndarray, b: np.ndarray) -> bool:
    kernel = np.ones((3, 3), np.uint8)
    grow_a = cv2.dilate(a.astype(np.uint8), kernel) > 0
    grow_b = cv2.dilate(b.astype(np.uint8), kernel) > 0
    return bool(np.all(a <= grow_b) and np.all(b <= grow_a))


def test_utm_orthophoto_imports_to_3857_with_buildings_on_their_pixels(
    tmp_path: Path, capsys
) -> None:
    out = tmp_path / "map"
    assert (
        main(["tiles", "--from-geotiff", str(SOLARIS / "sample_geotiff.tif"), "--out", str(out)])
        == 0
    )
    assert main(["check", str(out)]) == 0
    assert "OK" in capsys.readouterr().out
    map_dir = MapDir.open(out)
    georef = map_dir.georef
    assert georef.crs == "EPSG:3857" and georef.zoom is None
    assert georef.meters_per_pixel == pytest.approx(0.5, rel=0.01)  # the source's 0.5 m
    assert georefs_agree(read_geotiff_georef(out / "img.tif"), georef) is None
    image = map_dir.read_image()
    assert image.shape == (georef.height, georef.width, 3) and image.dtype == np.uint8
    assert image.std() > 20  # the panchromatic uint16 was stretched, not flattened
    # The footprint mask of the polygons on the source's own UTM pixel grid (rasterio,
    # independent of mafs), reprojected the same way, lands on the same grid...
    mask = reproject_to_mercator(
        _utm_footprint_mask(tmp_path / "fp_mask_utm.tif"), georef.meters_per_pixel, "nearest"
    )
    assert georefs_agree(mask.georef, georef) is None
    footprints = mask.pixels > 0
    # ...and the building polygons, put on the map through map.json's georeference, cover
    # the same pixels within 1 px.
    polygons = _building_polygons_on(georef)
    assert footprints.sum() > 20_000 and polygons.sum() > 20_000
    assert _within_one_pixel(polygons, footprints)
    iou = (polygons & footprints).sum() / (polygons | footprints).sum()
    assert iou > 0.9
    # Off by 3 px, the same comparison fails: the test can tell.
    assert not _within_one_pixel(np.roll(polygons, 3, axis=1), footprints)


def test_orthophoto_without_crs_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    out = tmp_path / "map"
    assert (
        main(["tiles", "--from-geotiff", str(SOLARIS / "sample_fp_mask.tif"), "--out", str(out)])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sample_fp_mask.tif" in err and "no CRS" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_map_dir_with_only_img_tif_is_completed(tmp_path: Path) -> None:
    first = tmp_path / "imported"
    assert (
        main(
            [
                "tiles",
                "--from-geotiff",
                str(SOLARIS / "sample_geotiff.tif"),
                "--out",
                str(first),
                "--cog",
            ]
        )
        == 0
    )
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copyfile(first / "img.tif", bare / "img.tif")
    assert main(["tiles", "--complete", str(bare)]) == 0
    assert sorted(p.name for p in bare.iterdir()) == [
        "detail.txt",
        "img.png",
        "img.tif",
        "map.json",
    ]
    assert MapDir.open(bare).georef == MapDir.open(first).georef
    assert np.array_equal(decode_image(bare / "img.png"), decode_image(first / "img.png"))
    assert main(["check", str(bare)]) == 0
    assert main(["tiles", "--complete", str(bare)]) == 2  # already complete


def test_check_reports_a_geotiff_that_disagrees_with_map_json(tmp_path: Path, capsys) -> None:
    out = tmp_path / "map"
    assert (
        main(["tiles", "--from-geotiff", str(SOLARIS / "sample_geotiff.tif"), "--out", str(out)])
        == 0
    )
    georef = MapDir.open(out).georef
    b = georef.bounds
    (west,), _ = offsets_to_lonlat([5.0], [0.0], lon0=b.west, lat0=b.north)
    shifted = MapGeoref(georef.width, georef.height, Bounds(float(west), b.south, b.east, b.north))
    labels = np.zeros((georef.height, georef.width), np.uint8)
    write_geotiff(out / "label.tif", labels, shifted)
    capsys.readouterr()
    assert main(["check", str(out)]) == 1
    assert "label.tif: disagrees with map.json: bounds differ" in capsys.readouterr().out
    write_geotiff(
        out / "label.tif", labels[:, 1:], georef.with_size(georef.width - 1, georef.height)
    )
    assert main(["check", str(out)]) == 1
    assert "size" in capsys.readouterr().out


# ----------------------------------------------------------------------------- wildnav


def _wildnav_corners() -> dict[str, str]:
    with (WILDNAV / "map.csv").open() as handle:
        rows = list(csv.reader(handle, skipinitialspace=True))
    return {Path(r[0]).stem: ",".join(v.strip() for v in r[1:5]) for r in rows[1:]}


def _place(tmp_path: Path, name: str, corners: str) -> MapDir:
    out = tmp_path / name
    image = WILDNAV / f"{name}.jpg"
    assert (
        main(["tiles", "--from-corners", str(image), "--corners", corners, "--out", str(out)]) == 0
    )
    assert main(["check", str(out)]) == 0
    return MapDir.open(out)


def _profile(map_dir: MapDir, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(map_dir.read_image(), cv2.COLOR_RGB2GRAY).astype(np.float32)
    col, row = map_dir.georef.lonlat_to_pixel(lon=lon, lat=lat)
    values = cv2.remap(
        grey, (col - 0.5).astype(np.float32), (row - 0.5).astype(np.float32), cv2.INTER_LINEAR
    )
    profile = values.mean(axis=0).astype(np.float64)
    return profile - cv2.GaussianBlur(profile[None, :], (0, 0), 8)[0]


def _edge_offset_px(p: np.ndarray, q: np.ndarray, samples_per_px: int) -> float:
    """Sub-pixel shift of q against p that correlates best (in map pixels)."""

    def score(s: int) -> float:
        a, b = (p[s:], q[: len(q) - s]) if s >= 0 else (p[:s], q[-s:])
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    shifts = np.arange(-12 * samples_per_px, 12 * samples_per_px + 1)
    scores = np.array([score(int(s)) for s in shifts])
    i = int(np.argmax(scores))
    y0, y1, y2 = scores[i - 1], scores[i], scores[i + 1]
    return float(shifts[i] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)) / samples_per_px


def _across_edges(maps: dict[str, MapDir]) -> tuple[float, float]:
    """Misalignment in px along the 00|02 (horizontal) and 02|03 (vertical) shared edges."""
    a, b, c = maps["sat_map_00"], maps["sat_map_02"], maps["sat_map_03"]
    k = 4
    px = a.georef.meters_per_pixel
    # 00 lies north of 02: compare the rows just north and just south of the shared edge.
    edge_lat = (a.georef.bounds.south + b.georef.bounds.north) / 2
    west = max(a.georef.bounds.west, b.georef.bounds.west)
    east = min(a.georef.bounds.east, b.georef.bounds.east)
    step = (a.georef.bounds.east - a.georef.bounds.west) / a.georef.width / k
    lon = np.arange(west + 4 * step, east - 4 * step, step)
    rows = [offsets_to_lonlat(0.0, d * px, lon0=lon[0], lat0=edge_lat)[1] for d in (0.5, 1.5, 2.5)]
    north = _profile(a, np.tile(lon, (3, 1)), np.repeat(np.array(rows)[:, None], len(lon), 1))
    south = _profile(
        b, np.tile(lon, (3, 1)), np.repeat(2 * edge_lat - np.array(rows)[:, None], len(lon), 1)
    )
    horizontal = _edge_offset_px(north, south, k)
    # 03 lies east of 02.
    edge_lon = (b.georef.bounds.east + c.georef.bounds.west) / 2
    south_edge = max(b.georef.bounds.south, c.georef.bounds.south)
    north_edge = min(b.georef.bounds.north, c.georef.bounds.north)
    step = (b.georef.bounds.north - b.georef.bounds.south) / b.georef.height / k
    lat = np.arange(south_edge + 4 * step, north_edge - 4 * step, step)
    cols = [offsets_to_lonlat(d * px, 0.0, lon0=edge_lon, lat0=lat[0])[0] for d in (0.5, 1.5, 2.5)]
    west_side = _profile(
        b, np.repeat(2 * edge_lon - np.array(cols)[:, None], len(lat), 1), np.tile(lat, (3, 1))
    )
    east_side = _profile(c, np.repeat(np.array(cols)[:, None], len(lat), 1), np.tile(lat, (3, 1)))
    return horizontal, _edge_offset_px(west_side, east_side, k)


def test_wildnav_images_placed_by_corners_line_up_along_shared_edges(tmp_path: Path) -> None:
    corners = _wildnav_corners()
    maps = {name: _place(tmp_path, name, corners[name]) for name in sorted(corners)}
    assert maps["sat_map_00"].georef.meters_per_pixel == pytest.approx(0.27, abs=0.01)
    horizontal, vertical = _across_edges(maps)
    # Measured 1.2 px and 0.8 px (0.3 m, 0.2 m): the corners are given to 1e-6 degrees.
    assert abs(horizontal) < 1.5 and abs(vertical) < 1.5
    # Placing 03 2 m (7 px) too far north is seen along its edge with 02.
    tl_lat, tl_lon, br_lat, br_lon = (float(v) for v in corners["sat_map_03"].split(","))
    d_lat = float(offsets_to_lonlat(0.0, 2.0, lon0=tl_lon, lat0=tl_lat)[1]) - tl_lat
    shifted = f"{tl_lat + d_lat},{tl_lon},{br_lat + d_lat},{br_lon}"
    maps["sat_map_03"] = _place(tmp_path / "shifted", "sat_map_03", shifted)
    _, moved = _across_edges(maps)
    assert abs(moved - vertical) > 5


def test_four_corners_warp_matches_the_north_up_placement() -> None:
    tl_lat, tl_lon, br_lat, br_lon = (float(v) for v in _wildnav_corners()["sat_map_02"].split(","))
    image = decode_image(WILDNAV / "sat_map_02.jpg")
    two = place_by_corners(image, Corners(((tl_lat, tl_lon), (br_lat, br_lon))))
    quad = Corners(((tl_lat, tl_lon), (tl_lat, br_lon), (br_lat, br_lon), (br_lat, tl_lon)))
    four = place_by_corners(image, quad)
    assert (four.georef.width, four.georef.height) == (two.georef.width, two.georef.height)
    # Same area; the warp makes square pixels, so the south edge may move < 1/2 px.
    assert georefs_agree(four.georef, two.georef, tolerance_px=0.5) is None
    difference = np.abs(four.pixels.astype(int) - two.pixels.astype(int))
    assert np.median(difference) <= 1 and difference[2:-2, 2:-2].mean() < 4
    # A rotated quad (90 degrees clockwise) puts the image's top-left corner at the north-east.
    rotated = Corners(((tl_lat, br_lon), (br_lat, br_lon), (br_lat, tl_lon), (tl_lat, tl_lon)))
    turned = place_by_corners(image, rotated)
    assert turned.nodata is not None
    expected = cv2.resize(np.rot90(image, -1), (turned.georef.width, turned.georef.height))
    assert np.abs(turned.pixels.astype(int) - expected.astype(int))[4:-4, 4:-4].mean() < 25
