from __future__ import annotations

import math

import mercantile
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pyproj import Geod

from mafs_tools.errors import GeoreferenceError, InputError
from mafs_tools.geo import (
    MAX_MERCATOR_LAT,
    Bounds,
    MapGeoref,
    Pose,
    Tile,
    angle_difference_deg,
    local_offsets_m,
    lonlat_to_mercator,
    mercator_resolution,
    mercator_to_lonlat,
    offsets_to_lonlat,
    tile_bounds,
    tile_of,
    tiles_covering,
)

LIGONG = MapGeoref(7615, 5258, Bounds(120.3301, 30.3002, 120.3506, 30.3179))


@settings(max_examples=300, deadline=None)
@given(
    col=st.floats(0, 7615, allow_nan=False),
    row=st.floats(0, 5258, allow_nan=False),
    crs=st.sampled_from(["EPSG:3857", "EPSG:4326"]),
)
def test_pixel_lonlat_round_trip_below_1e6_px(col: float, row: float, crs: str) -> None:
    georef = MapGeoref(7615, 5258, LIGONG.bounds, crs=crs)
    lon, lat = georef.pixel_to_lonlat(col, row)
    col2, row2 = georef.lonlat_to_pixel(lon=lon, lat=lat)
    assert abs(col2 - col) < 1e-6
    assert abs(row2 - row) < 1e-6


def test_round_trip_vectorised() -> None:
    rng = np.random.default_rng(1)
    cols = rng.uniform(0, LIGONG.width, 10_000)
    rows = rng.uniform(0, LIGONG.height, 10_000)
    lon, lat = LIGONG.pixel_to_lonlat(cols, rows)
    back = LIGONG.lonlat_to_pixel(lon=lon, lat=lat)
    assert np.max(np.abs(back[0] - cols)) < 1e-6
    assert np.max(np.abs(back[1] - rows)) < 1e-6


def test_corners_map_to_bounds() -> None:
    lon, lat = LIGONG.pixel_to_lonlat([0, LIGONG.width], [0, LIGONG.height])
    assert lon[0] == pytest.approx(120.3301, abs=1e-12)
    assert lat[0] == pytest.approx(30.3179, abs=1e-12)
    assert lon[1] == pytest.approx(120.3506, abs=1e-12)
    assert lat[1] == pytest.approx(30.3002, abs=1e-12)


def test_mercator_rows_are_not_linear_in_latitude() -> None:
    """The mid-latitude lies north of the mid-row in Web Mercator, as it must."""
    _, mid_lat_row = LIGONG.lonlat_to_pixel(lon=120.34, lat=(30.3002 + 30.3179) / 2)
    legacy = MapGeoref(7615, 5258, LIGONG.bounds, crs="EPSG:4326")
    _, legacy_row = legacy.lonlat_to_pixel(lon=120.34, lat=(30.3002 + 30.3179) / 2)
    assert legacy_row == pytest.approx(5258 / 2)
    assert mid_lat_row != pytest.approx(5258 / 2, abs=0.01)


def test_mercator_matches_mercantile() -> None:
    for lon, lat in [(24.94, 60.17), (120.33, 30.31), (-122.4, 37.8), (0.0, 0.0)]:
        x, y = lonlat_to_mercator(lon, lat)
        ex, ey = mercantile.xy(lon, lat)
        assert x == pytest.approx(ex, abs=1e-6)
        assert y == pytest.approx(ey, abs=1e-6)
        back = mercator_to_lonlat(x, y)
        assert back[0] == pytest.approx(lon, abs=1e-12)
        assert back[1] == pytest.approx(lat, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    lon=st.floats(-179.99, 179.99),
    lat=st.floats(-85.0, 85.0),
    zoom=st.integers(0, 22),
)
def test_tile_math_matches_mercantile(lon: float, lat: float, zoom: int) -> None:
    # Points within 1e-7 tile of a tile edge may round either way in either library: lat
    # 1.8e-12 N at zoom 18 (1.3e-9 tile north of the equator) is row 131071 here, rightly,
    # and 131072 in mercantile, which projects latitude by another formula.
    fx, fy = mercantile.xy(lon, lat)
    n = 2**zoom
    frac = (
        (fx + 20037508.342789244) / 40075016.68557849 * n,
        (20037508.342789244 - fy) / 40075016.68557849 * n,
    )
    assume(all(abs(f - round(f)) > 1e-7 for f in frac))
    tile = tile_of(lon, lat, zoom)
    expected = mercantile.tile(lon, lat, zoom)
    assert (tile.x, tile.y, tile.z) == (expected.x, expected.y, expected.z)
    b = tile_bounds(tile)
    eb = mercantile.bounds(expected)
    for mine, theirs in zip((b.west, b.south, b.east, b.north), eb, strict=True):
        assert mine == pytest.approx(theirs, abs=1e-9)


def test_tiles_covering_matches_mercantile() -> None:
    box = Bounds(24.9352, 60.1642, 24.9534, 60.1791)
    mine = {(t.x, t.y) for t in tiles_covering(box, 17)}
    theirs = {(t.x, t.y) for t in mercantile.tiles(*box.as_dict().values(), zooms=17)}
    assert mine == theirs
    tile = Tile(296_446, 148_152, 19)
    exact = tile_bounds(tile)
    assert list(tiles_covering(exact, 19)) == [tile]


def test_mosaic_tile_corners_fall_on_multiples_of_256() -> None:
    first = Tile(296_440, 148_150, 19)
    k = 4
    georef = MapGeoref.from_tiles(first, Tile(first.x + k, first.y + k - 1, 19))
    assert (georef.width, georef.height) == ((k + 1) * 256, k * 256)
    for dx in range(k + 1):
        for dy in range(k):
            b = tile_bounds(Tile(first.x + dx, first.y + dy, 19))
            col, row = georef.lonlat_to_pixel(lon=[b.west, b.east], lat=[b.north, b.south])
            np.testing.assert_allclose(col, [256 * dx, 256 * (dx + 1)], atol=1e-6)
            np.testing.assert_allclose(row, [256 * dy, 256 * (dy + 1)], atol=1e-6)


def test_from_bounds_at_zoom_aligns_to_pyramid() -> None:
    box = Bounds(24.9352, 60.1642, 24.9534, 60.1791)
    georef = MapGeoref.from_bounds_at_zoom(box, 19)
    x0, _ = lonlat_to_mercator(georef.bounds.west, georef.bounds.north)
    res = mercator_resolution(19)
    assert ((x0 + math.pi * 6378137.0) / res) == pytest.approx(
        round((x0 + math.pi * 6378137.0) / res), abs=1e-6
    )
    assert georef.bounds.west <= box.west and georef.bounds.east >= box.east
    assert georef.bounds.south <= box.south and georef.bounds.north >= box.north
    # zoom 19 at 60.17 N: 0.2986 m/px * cos(60.17) = 0.1486 m/px
    assert georef.meters_per_pixel == pytest.approx(
        0.29858 * math.cos(math.radians(60.1717)), rel=1e-3
    )


# boxes touching the antimeridian or the edge of Web Mercator (issue 26: TB10, TB12, TB13, TB15, TB16)
EDGE_BOXES = [
    pytest.param((-180, -85.05, 180, 85.05), 0, (256, 256), id="TB10-whole-world-z0"),
    pytest.param((-179.9, -85, 179.9, 85), 0, (256, 256), id="TB12-inside-the-globe-z0"),
    pytest.param((-179.9, -85, 179.9, 85), 1, (512, 512), id="TB13-inside-the-globe-z1"),
    pytest.param((179.999, -16.5, 179.99999, -16.49), 17, (94, 973), id="TB15-fiji-east"),
    pytest.param((-180, -16.5, -179.999, -16.49), 17, (94, 973), id="TB16-fiji-west"),
]


@pytest.mark.parametrize(("box", "zoom", "size"), EDGE_BOXES)
def test_a_grid_at_the_edge_of_the_world_ends_exactly_there(
    box: tuple[float, float, float, float], zoom: int, size: tuple[int, int]
) -> None:
    georef = MapGeoref.from_bounds_at_zoom(Bounds(*box), zoom)
    assert (georef.width, georef.height) == size
    b = georef.bounds
    assert b.west >= -180.0 and b.east <= 180.0
    assert b.south >= -MAX_MERCATOR_LAT and b.north <= MAX_MERCATOR_LAT
    assert (b.west == -180.0) == (box[0] <= -179.9) and (b.east == 180.0) == (box[2] >= 179.9)


@settings(max_examples=300, deadline=None)
@given(
    west=st.floats(-180, 180),
    width=st.floats(1e-7, 360),
    south=st.floats(-85.05, 85.05),
    height=st.floats(1e-7, 170.1),
    zoom=st.integers(0, 22),
)
def test_every_box_in_the_globe_has_a_grid_inside_it(
    west: float, width: float, south: float, height: float, zoom: int
) -> None:
    east, north = min(west + width, 180.0), min(south + height, 85.05)
    assume(west < east and south < north)
    box = Bounds(west, south, east, north)
    georef = MapGeoref.from_bounds_at_zoom(box, zoom)
    b = georef.bounds
    assert -180.0 <= b.west <= box.west + 1e-9 and box.east - 1e-9 <= b.east <= 180.0
    assert b.south <= box.south + 1e-9 and box.north - 1e-9 <= b.north
    assert georef.width <= 256 << zoom and georef.height <= 256 << zoom


def test_meters_pixels_conversion() -> None:
    lat = LIGONG.bounds.center[1]
    mpp = LIGONG.meters_per_pixel
    assert mpp == pytest.approx(0.2583, rel=0.01)  # the value dataset-format.md quotes
    assert LIGONG.meters_to_pixels(100.0, lat) == pytest.approx(100.0 / mpp, rel=1e-9)
    assert LIGONG.pixels_to_meters(LIGONG.meters_to_pixels(37.0)) == pytest.approx(37.0)


def test_local_offsets_round_trip_and_scale() -> None:
    east, north = local_offsets_m(lon=24.95, lat=60.18, lon0=24.94, lat0=60.17)
    assert north == pytest.approx(1113.2, rel=1e-3)
    assert east == pytest.approx(553.4, rel=2e-3)
    lon, lat = offsets_to_lonlat(east, north, lon0=24.94, lat0=60.17)
    assert (lon, lat) == (pytest.approx(24.95, abs=1e-12), pytest.approx(60.18, abs=1e-12))


@pytest.mark.parametrize(
    ("lat0", "stated_percent"),
    [(0.0, 0.68), (30.0, 0.42), (45.0, 0.17), (60.0, 0.26), (70.0, 0.32)],
)
def test_local_offsets_against_the_wgs84_geodesic(lat0: float, stated_percent: float) -> None:
    """The scale error the docstring of local_offsets_m states, measured with pyproj."""
    geod = Geod(ellps="WGS84")
    azimuth = np.linspace(0.0, 360.0, 72, endpoint=False)
    errors = []
    for distance in (100.0, 1000.0, 5000.0):
        n = len(azimuth)
        lon, lat, _ = geod.fwd(np.full(n, 24.94), np.full(n, lat0), azimuth, np.full(n, distance))
        east, north = local_offsets_m(lon=lon, lat=lat, lon0=24.94, lat0=lat0)
        errors.append(np.abs(np.hypot(east, north) - distance) / distance)
    worst_percent = 100 * float(np.max(errors))
    # A scale error: the same share of the distance at 100 m and at 5 km.
    assert worst_percent == pytest.approx(stated_percent, abs=0.01)
    assert 100 * float(np.max(errors[0])) == pytest.approx(worst_percent, abs=0.03)


def test_local_offsets_share_the_map_scale() -> None:
    """Metres from local_offsets_m and from a map's meters_per_pixel agree (same sphere)."""
    georef = MapGeoref.from_tiles(Tile(296_440, 148_150, 19), Tile(296_447, 148_157, 19))
    lon0, lat0 = georef.bounds.center
    col0, row0 = georef.lonlat_to_pixel(lon=lon0, lat=lat0)
    lon, lat = georef.pixel_to_lonlat(col0 + 1000.0, row0 - 500.0)
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=lon0, lat0=lat0)
    mpp = georef.meters_per_pixel
    assert float(east) == pytest.approx(1000.0 * mpp, rel=2e-3)
    assert float(north) == pytest.approx(500.0 * mpp, rel=2e-3)


def test_value_types_validate() -> None:
    with pytest.raises(GeoreferenceError, match="west < east"):
        Bounds(10, 0, 5, 1)
    with pytest.raises(InputError, match="does not exist"):
        Tile(2, 0, 1)
    with pytest.raises(GeoreferenceError):
        MapGeoref(0, 10, LIGONG.bounds)
    assert Pose(lat=1.0, lon=2.0, alt_m=100.0, yaw_deg=370.0).yaw_deg == pytest.approx(10.0)
    with pytest.raises(ValueError):  # GeoreferenceError is also a ValueError
        Pose(lat=95.0, lon=0.0, alt_m=1.0, yaw_deg=0.0)


def test_angle_difference_wraps() -> None:
    np.testing.assert_allclose(
        angle_difference_deg([359.0, 1.0, 180.0], [1.0, 359.0, 0.0]), [-2.0, 2.0, -180.0]
    )
