"""Georeferencing core: value types, spherical Web Mercator, XYZ tiles, map pixel grids.

Conventions
-----------
* Longitudes and latitudes are WGS84 degrees; Web Mercator coordinates are EPSG:3857 metres.
* Map pixel coordinates are ``(col, row)`` floats measured from the *outer* top-left corner of
  the top-left pixel: pixel ``(i, j)`` covers ``col in [i, i+1)``, ``row in [j, j+1)`` and its
  centre is ``(i + 0.5, j + 0.5)``. This is the convention of ``dataset-format.md``.
* Every conversion accepts scalars or numpy arrays and broadcasts; it returns ``float64``.

Nothing here does I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mafs_tools.errors import GeoreferenceError, InputError

if TYPE_CHECKING:
    import torch

EARTH_RADIUS_M = 6378137.0
"""Radius of the sphere of spherical Web Mercator (EPSG:3857): the WGS84 equatorial radius
(semi-major axis), metres; not the mean radius (6,371,008.8 m)."""
ORIGIN_SHIFT_M = math.pi * EARTH_RADIUS_M
"""Half the extent of the Web Mercator square, metres."""
MAX_MERCATOR_LAT = 85.051128779806604
"""Latitude at which the Web Mercator square ends, degrees."""
TILE_SIZE_PX = 256

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------------------- value types


@dataclass(frozen=True)
class Bounds:
    """A lon/lat box in WGS84 degrees: the outer edges of the area it covers."""

    west: float
    south: float
    east: float
    north: float

    def __post_init__(self) -> None:
        values = (self.west, self.south, self.east, self.north)
        if not all(math.isfinite(v) for v in values):
            raise GeoreferenceError(f"bounds must be finite numbers, got {values}")
        if not (self.west < self.east and self.south < self.north):
            raise GeoreferenceError(
                f"bounds need west < east and south < north, got west={self.west} "
                f"south={self.south} east={self.east} north={self.north}"
            )
        if not (self.west >= -180 and self.east <= 180 and self.south >= -90 and self.north <= 90):
            raise GeoreferenceError(f"bounds outside the globe: {values}")

    @property
    def center(self) -> tuple[float, float]:
        """(lon, lat) of the centre in degrees (midpoint in Web Mercator)."""
        x0, y0 = lonlat_to_mercator(self.west, self.south)
        x1, y1 = lonlat_to_mercator(self.east, self.north)
        lon, lat = mercator_to_lonlat((x0 + x1) / 2, (y0 + y1) / 2)
        return float(lon), float(lat)

    def contains(self, lon: ArrayLike, lat: ArrayLike) -> NDArray[np.bool_]:
        """Whether points lie inside (edges included)."""
        lon, lat = np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
        return (lon >= self.west) & (lon <= self.east) & (lat >= self.south) & (lat <= self.north)

    def as_dict(self) -> dict[str, float]:
        return {"west": self.west, "south": self.south, "east": self.east, "north": self.north}

    @classmethod
    def from_mercator(cls, left: float, bottom: float, right: float, top: float) -> Bounds:
        """The lon/lat box of an EPSG:3857 rectangle (metres). An edge on the edge of the
        Web Mercator square is exactly +-180 / +-85.0511 degrees: the rounding of the
        inverse projection (-180.00000000000003) is clamped, within 1e-9 degrees only, so
        a rectangle really past the square is still refused."""
        lon, lat = mercator_to_lonlat(np.array([left, right]), np.array([bottom, top]))
        lon = np.where(np.abs(np.abs(lon) - 180.0) < 1e-9, np.clip(lon, -180.0, 180.0), lon)
        edge = np.abs(np.abs(lat) - MAX_MERCATOR_LAT) < 1e-9
        lat = np.where(edge, np.clip(lat, -MAX_MERCATOR_LAT, MAX_MERCATOR_LAT), lat)
        (west, east), (south, north) = lon.tolist(), lat.tolist()
        return cls(west, south, east, north)


@dataclass(frozen=True, kw_only=True)
class Pose:
    """A camera pose: WGS84 position, height above ground and heading.

    ``yaw_deg`` is the heading of the top edge of the image, degrees clockwise from true
    north, normalised to [0, 360).
    """

    lat: float
    lon: float
    alt_m: float
    yaw_deg: float

    def __post_init__(self) -> None:
        if not (-90 <= self.lat <= 90 and -180 <= self.lon <= 180):
            raise GeoreferenceError(
                f"pose position outside the globe: lat={self.lat} lon={self.lon}"
            )
        if not math.isfinite(self.alt_m) or not math.isfinite(self.yaw_deg):
            raise GeoreferenceError(f"pose altitude and yaw must be finite: {self}")
        object.__setattr__(self, "yaw_deg", float(self.yaw_deg) % 360.0)


@dataclass(frozen=True)
class Tile:
    """An XYZ (slippy map / Google) tile: column ``x``, row ``y`` from the north, zoom ``z``."""

    x: int
    y: int
    z: int

    def __post_init__(self) -> None:
        if not (0 <= self.z <= 30):
            raise InputError(f"tile zoom must be in 0..30, got {self.z}")
        n = 1 << self.z
        if not (0 <= self.x < n and 0 <= self.y < n):
            raise InputError(f"tile {self.x}/{self.y} does not exist at zoom {self.z}")


# ----------------------------------------------------------------------------- Web Mercator


def lonlat_to_mercator(lon: ArrayLike, lat: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Spherical Web Mercator forward projection: degrees -> EPSG:3857 metres."""
    lon = np.asarray(lon, dtype=np.float64)
    lat = np.clip(np.asarray(lat, dtype=np.float64), -MAX_MERCATOR_LAT, MAX_MERCATOR_LAT)
    x = np.radians(lon) * EARTH_RADIUS_M
    y = np.log(np.tan(np.pi / 4 + np.radians(lat) / 2)) * EARTH_RADIUS_M
    return x, y


def mercator_to_lonlat(x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Spherical Web Mercator inverse projection: EPSG:3857 metres -> degrees."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    lon = np.degrees(x / EARTH_RADIUS_M)
    lat = np.degrees(2 * np.arctan(np.exp(y / EARTH_RADIUS_M)) - np.pi / 2)
    return lon, lat


def mercator_resolution(zoom: int) -> float:
    """Web Mercator metres per pixel of a 256-px tile pyramid at ``zoom`` (at the equator)."""
    return 2 * ORIGIN_SHIFT_M / (TILE_SIZE_PX * (1 << zoom))


def ground_scale(lat: ArrayLike) -> FloatArray:
    """Ground metres per Web Mercator metre at a latitude: cos(lat)."""
    return np.cos(np.radians(np.asarray(lat, dtype=np.float64)))


def local_offsets_m(
    *, lon: ArrayLike, lat: ArrayLike, lon0: float, lat0: float
) -> tuple[FloatArray, FloatArray]:
    """East/north ground offsets in metres of points from a reference point.

    Equirectangular on a sphere of the WGS84 *equatorial* radius (6,378,137 m, the sphere
    of Web Mercator), so offsets share the scale of a map's ``meters_per_pixel``. Against
    the WGS84 geodesic (``pyproj.Geod``, tested) distances are off by a scale error that
    depends on the latitude, not on the distance: up to 0.68 % at the equator, 0.42 % at
    30 deg, 0.17 % at 45 deg, 0.26 % at 60 deg, 0.32 % at 70 deg (2.5 m per km at
    Helsinki). Localisation errors of tens of metres are thus measured to a few centimetres;
    absolute distances over kilometres are not centimetre-accurate.
    """
    lon = np.asarray(lon, dtype=np.float64)
    lat = np.asarray(lat, dtype=np.float64)
    east = np.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    north = np.radians(lat - lat0) * EARTH_RADIUS_M
    return east, north


def offsets_to_lonlat(
    east_m: ArrayLike, north_m: ArrayLike, *, lon0: float, lat0: float
) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`local_offsets_m`."""
    east = np.asarray(east_m, dtype=np.float64)
    north = np.asarray(north_m, dtype=np.float64)
    lat = lat0 + np.degrees(north / EARTH_RADIUS_M)
    lon = lon0 + np.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lon, lat


# ----------------------------------------------------------------------------- XYZ tiles


def tile_of(lon: float, lat: float, zoom: int) -> Tile:
    """The tile containing a point (points on an edge belong to the tile east/south of it)."""
    x, y = lonlat_to_mercator(lon, lat)
    n = 1 << zoom
    col = int(np.floor((x + ORIGIN_SHIFT_M) / (2 * ORIGIN_SHIFT_M) * n))
    row = int(np.floor((ORIGIN_SHIFT_M - y) / (2 * ORIGIN_SHIFT_M) * n))
    return Tile(min(max(col, 0), n - 1), min(max(row, 0), n - 1), zoom)


def tile_mercator_bounds(tile: Tile) -> tuple[float, float, float, float]:
    """(left, bottom, right, top) of a tile in EPSG:3857 metres."""
    size = 2 * ORIGIN_SHIFT_M / (1 << tile.z)
    left = -ORIGIN_SHIFT_M + tile.x * size
    top = ORIGIN_SHIFT_M - tile.y * size
    return left, top - size, left + size, top


def tile_bounds(tile: Tile) -> Bounds:
    """The lon/lat bounds of a tile."""
    return Bounds.from_mercator(*tile_mercator_bounds(tile))


def _fractional_tile(lon: float, lat: float, zoom: int) -> tuple[float, float]:
    x, y = lonlat_to_mercator(lon, lat)
    n = 1 << zoom
    return (
        float((x + ORIGIN_SHIFT_M) / (2 * ORIGIN_SHIFT_M) * n),
        float((ORIGIN_SHIFT_M - y) / (2 * ORIGIN_SHIFT_M) * n),
    )


def tiles_covering(bounds: Bounds, zoom: int) -> Iterator[Tile]:
    """Every tile at ``zoom`` that intersects ``bounds``, row by row from the north-west.

    A box edge lying on a tile edge (within 1e-9 tile) does not pull in the neighbour.
    """
    eps = 1e-9
    n = 1 << zoom
    fx0, fy0 = _fractional_tile(bounds.west, bounds.north, zoom)
    fx1, fy1 = _fractional_tile(bounds.east, bounds.south, zoom)
    x0, y0 = max(math.floor(fx0 + eps), 0), max(math.floor(fy0 + eps), 0)
    x1, y1 = min(math.ceil(fx1 - eps) - 1, n - 1), min(math.ceil(fy1 - eps) - 1, n - 1)
    for y in range(y0, max(y1, y0) + 1):
        for x in range(x0, max(x1, x0) + 1):
            yield Tile(x, y, zoom)


# ----------------------------------------------------------------------------- map grids

MapCrs = Literal["EPSG:3857", "EPSG:4326"]


@dataclass(frozen=True)
class MapGeoref:
    """The georeference of a map raster: its pixel grid and lon/lat bounds.

    With ``crs="EPSG:3857"`` (maps written by mafs, XYZ mosaics) the grid is uniform in Web
    Mercator metres. ``crs="EPSG:4326"`` is the legacy MAFS ``detail.txt`` reading: uniform
    in degrees (linear interpolation of lon/lat between the bounds).
    """

    width: int
    height: int
    bounds: Bounds
    crs: MapCrs = "EPSG:3857"
    zoom: int | None = None

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise GeoreferenceError(f"map size must be positive, got {self.width}x{self.height}")
        if self.crs not in ("EPSG:3857", "EPSG:4326"):
            raise GeoreferenceError(f"unsupported map crs {self.crs!r}: use EPSG:3857 or EPSG:4326")

    @classmethod
    def from_tiles(cls, top_left: Tile, bottom_right: Tile) -> MapGeoref:
        """The grid of a mosaic of tiles ``top_left .. bottom_right`` (inclusive), 256 px each."""
        if top_left.z != bottom_right.z:
            raise InputError("tiles of a mosaic must share one zoom level")
        if bottom_right.x < top_left.x or bottom_right.y < top_left.y:
            raise InputError("bottom-right tile must lie south-east of the top-left tile")
        nw = tile_bounds(top_left)
        se = tile_bounds(bottom_right)
        return cls(
            width=(bottom_right.x - top_left.x + 1) * TILE_SIZE_PX,
            height=(bottom_right.y - top_left.y + 1) * TILE_SIZE_PX,
            bounds=Bounds(nw.west, se.south, se.east, nw.north),
            zoom=top_left.z,
        )

    @classmethod
    def from_bounds_at_zoom(cls, bounds: Bounds, zoom: int) -> MapGeoref:
        """A grid at the pixel size of XYZ ``zoom`` whose pixels align with the tile pyramid.

        The bounds are expanded outwards to whole pixels of the pyramid, and the grid stays
        inside it: a box touching the antimeridian or the edge of Web Mercator (or the whole
        world at zoom 0) ends exactly at +-180 degrees / +-85.0511 degrees, never a rounding
        error past them.
        """
        res = mercator_resolution(zoom)
        extent = TILE_SIZE_PX * (1 << zoom)
        x0, y0 = lonlat_to_mercator(bounds.west, bounds.south)
        x1, y1 = lonlat_to_mercator(bounds.east, bounds.north)

        def pixel(value: float, rounding: Callable[[float], int]) -> int:
            return min(max(rounding(value), 0), extent)

        col0 = pixel((float(x0) + ORIGIN_SHIFT_M) / res, math.floor)
        col1 = pixel((float(x1) + ORIGIN_SHIFT_M) / res, math.ceil)
        row0 = pixel((ORIGIN_SHIFT_M - float(y1)) / res, math.floor)
        row1 = pixel((ORIGIN_SHIFT_M - float(y0)) / res, math.ceil)
        bounds = Bounds.from_mercator(
            col0 * res - ORIGIN_SHIFT_M,
            ORIGIN_SHIFT_M - row1 * res,
            col1 * res - ORIGIN_SHIFT_M,
            ORIGIN_SHIFT_M - row0 * res,
        )
        return cls(width=col1 - col0, height=row1 - row0, bounds=bounds, zoom=zoom)

    # -- projection helpers

    def _project(self, lon: ArrayLike, lat: ArrayLike) -> tuple[FloatArray, FloatArray]:
        if self.crs == "EPSG:3857":
            return lonlat_to_mercator(lon, lat)
        return np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)

    def _unproject(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        if self.crs == "EPSG:3857":
            return mercator_to_lonlat(x, y)
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)

    def _frame(self) -> tuple[float, float, float, float]:
        x0, y1 = self._project(self.bounds.west, self.bounds.north)
        x1, y0 = self._project(self.bounds.east, self.bounds.south)
        return float(x0), float(y0), float(x1), float(y1)

    # -- conversions

    def lonlat_to_pixel(self, *, lon: ArrayLike, lat: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """WGS84 degrees -> (col, row) map pixels (float, outer-corner convention)."""
        x, y = self._project(lon, lat)
        x0, y0, x1, y1 = self._frame()
        col = (x - x0) / (x1 - x0) * self.width
        row = (y1 - y) / (y1 - y0) * self.height
        return col, row

    def pixel_to_lonlat(self, col: ArrayLike, row: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(col, row) map pixels -> WGS84 degrees (lon, lat)."""
        col = np.asarray(col, dtype=np.float64)
        row = np.asarray(row, dtype=np.float64)
        x0, y0, x1, y1 = self._frame()
        x = x0 + col / self.width * (x1 - x0)
        y = y1 - row / self.height * (y1 - y0)
        return self._unproject(x, y)

    def contains_pixel(self, col: ArrayLike, row: ArrayLike) -> NDArray[np.bool_]:
        """Whether pixel coordinates fall on the map."""
        col = np.asarray(col, dtype=np.float64)
        row = np.asarray(row, dtype=np.float64)
        return (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)

    def meters_per_pixel_at(self, lat: ArrayLike) -> FloatArray:
        """True ground metres per pixel (along x) at a latitude."""
        lat = np.asarray(lat, dtype=np.float64)
        x0, _y0, x1, _y1 = self._frame()
        if self.crs == "EPSG:3857":
            return (x1 - x0) / self.width * ground_scale(lat)
        return np.radians((x1 - x0) / self.width) * EARTH_RADIUS_M * ground_scale(lat)

    @property
    def meters_per_pixel(self) -> float:
        """True ground metres per pixel at the centre of the map."""
        return float(self.meters_per_pixel_at(self.bounds.center[1]))

    def meters_to_pixels(self, meters: ArrayLike, lat: ArrayLike | None = None) -> FloatArray:
        """Ground metres -> map pixels at ``lat`` (default: the map centre)."""
        mpp = self.meters_per_pixel if lat is None else self.meters_per_pixel_at(lat)
        return np.asarray(meters, dtype=np.float64) / mpp

    def pixels_to_meters(self, pixels: ArrayLike, lat: ArrayLike | None = None) -> FloatArray:
        """Map pixels -> ground metres at ``lat`` (default: the map centre)."""
        mpp = self.meters_per_pixel if lat is None else self.meters_per_pixel_at(lat)
        return np.asarray(pixels, dtype=np.float64) * mpp

    def with_size(self, width: int, height: int) -> MapGeoref:
        """The same area on a grid of another size (a resampled copy of the map)."""
        return MapGeoref(width, height, self.bounds, self.crs, self.zoom)


# ----------------------------------------------------------------------------- angles


def wrap_degrees(angle: ArrayLike) -> FloatArray:
    """Angles normalised to [0, 360) degrees."""
    return np.mod(np.asarray(angle, dtype=np.float64), 360.0)


def angle_difference_deg(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Signed smallest difference ``a - b`` in degrees, in [-180, 180)."""
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.mod(diff + 180.0, 360.0) - 180.0


# ----------------------------------------------------------------------------- body frame

Planar = TypeVar("Planar", float, FloatArray, "torch.Tensor")
"""A float, a numpy float64 array or a torch tensor: what the body-frame rotations take."""


def _sin_cos_deg(yaw_deg: Planar) -> tuple[Planar, Planar]:
    if isinstance(yaw_deg, float | int):
        rad = math.radians(yaw_deg)
        return math.sin(rad), math.cos(rad)
    if isinstance(yaw_deg, np.ndarray):
        rad_array = np.radians(yaw_deg)
        return np.sin(rad_array), np.cos(rad_array)
    rad_tensor = yaw_deg.deg2rad()  # a torch tensor, without importing torch here
    return rad_tensor.sin(), rad_tensor.cos()


def body_to_east_north(
    forward_m: Planar, right_m: Planar, yaw_deg: Planar
) -> tuple[Planar, Planar]:
    """A displacement in the body frame (``forward_m`` along the image's top edge,
    ``right_m`` to its right) -> (east, north) metres, for a heading ``yaw_deg`` clockwise
    from north. Floats, numpy arrays or torch tensors; they broadcast."""
    sin, cos = _sin_cos_deg(yaw_deg)
    return forward_m * sin + right_m * cos, forward_m * cos - right_m * sin


def east_north_to_body(east_m: Planar, north_m: Planar, yaw_deg: Planar) -> tuple[Planar, Planar]:
    """The inverse of :func:`body_to_east_north`: (east, north) metres -> (forward, right)."""
    sin, cos = _sin_cos_deg(yaw_deg)
    return east_m * sin + north_m * cos, east_m * cos - north_m * sin
