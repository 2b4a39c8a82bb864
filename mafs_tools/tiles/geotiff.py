"""GeoTIFF I/O for maps (rasterio): write a map raster with its georeference, read the
georeference back, reproject an orthophoto to EPSG:3857 and place an image by its corners.

Map GeoTIFFs are tiled (256 x 256 blocks), DEFLATE-compressed with a horizontal predictor,
and carry the map's CRS (EPSG:3857, or EPSG:4326 for legacy ``detail.txt`` maps); with
``cog=True`` they are Cloud-Optimised GeoTIFFs (GDAL's COG driver: overviews, ordered
blocks). Every writer is atomic: it writes a temporary file beside the target and renames it.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import FormatError, GeoreferenceError, InputError, MissingFileError
from mafs_tools.geo import (
    ORIGIN_SHIFT_M,
    Bounds,
    MapGeoref,
    ground_scale,
    lonlat_to_mercator,
    mercator_to_lonlat,
)

if TYPE_CHECKING:
    from rasterio.io import DatasetWriter
    from rasterio.transform import Affine

BLOCK_PX = 256
"""Block (internal tile) size of the GeoTIFFs written here."""


def _quiet_env() -> Any:
    """A rasterio environment that writes no ``.aux.xml`` side files."""
    import rasterio

    return rasterio.Env(GDAL_PAM_ENABLED="NO", CPL_LOG_ERRORS="OFF")


def map_transform(georef: MapGeoref) -> Affine:
    """The affine pixel -> CRS transform of a map grid (metres for 3857, degrees for 4326)."""
    from rasterio.transform import Affine

    b = georef.bounds
    left, bottom, right, top = b.west, b.south, b.east, b.north
    if georef.crs == "EPSG:3857":
        xs, ys = lonlat_to_mercator([b.west, b.east], [b.south, b.north])
        left, right, bottom, top = float(xs[0]), float(xs[1]), float(ys[0]), float(ys[1])
    return Affine(
        (right - left) / georef.width, 0.0, left, 0.0, -(top - bottom) / georef.height, top
    )


def _temporary_beside(path: Path, suffix: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(name)


def _profile(georef: MapGeoref, bands: int, dtype: str) -> dict[str, Any]:
    from rasterio.crs import CRS

    return {
        "driver": "GTiff",
        "width": georef.width,
        "height": georef.height,
        "count": bands,
        "dtype": dtype,
        "crs": CRS.from_string(georef.crs),
        "transform": map_transform(georef),
        "tiled": True,
        "blockxsize": BLOCK_PX,
        "blockysize": BLOCK_PX,
        "compress": "deflate",
        "predictor": 2,
        "interleave": "pixel",
        "photometric": "RGB" if bands == 3 else "MINISBLACK",
        "BIGTIFF": "IF_SAFER",
    }


@contextlib.contextmanager
def open_geotiff_writer(
    path: str | os.PathLike[str],
    georef: MapGeoref,
    bands: int,
    dtype: str = "uint8",
    cog: bool = False,
) -> Iterator[DatasetWriter]:
    """Open a map GeoTIFF for windowed writing; the file appears under ``path`` only when
    the ``with`` block ends without an error."""
    import rasterio
    import rasterio.shutil

    target = Path(path)
    tmp = _temporary_beside(target, ".tif.part")
    try:
        with _quiet_env(), rasterio.open(tmp, "w", **_profile(georef, bands, dtype)) as dataset:
            yield dataset
        if cog:
            cog_tmp = _temporary_beside(target, ".cog.part")
            try:
                with _quiet_env():
                    rasterio.shutil.copy(
                        tmp, cog_tmp, driver="COG", COMPRESS="DEFLATE", PREDICTOR="YES",
                        BLOCKSIZE=BLOCK_PX, OVERVIEWS="AUTO", BIGTIFF="IF_SAFER",
                    )  # fmt: skip
                cog_tmp.replace(target)
            finally:
                cog_tmp.unlink(missing_ok=True)
        else:
            tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)


def write_geotiff(
    path: str | os.PathLike[str],
    array: NDArray[np.generic],
    georef: MapGeoref,
    cog: bool = False,
) -> Path:
    """Write an (H, W) or (H, W, C) raster as a map GeoTIFF with ``georef`` (atomic)."""
    if array.shape[:2] != (georef.height, georef.width):
        raise InputError(
            f"{path}: raster of {array.shape[1]}x{array.shape[0]} for a "
            f"{georef.width}x{georef.height} map"
        )
    bands = 1 if array.ndim == 2 else array.shape[2]
    with open_geotiff_writer(path, georef, bands, str(array.dtype), cog) as dataset:
        if array.ndim == 2:
            dataset.write(array, 1)
        else:
            dataset.write(np.moveaxis(array, 2, 0))
    return Path(path)


def geotiff_to_png(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Copy a uint8 GeoTIFF to a plain PNG, streaming (GDAL's PNG driver), atomically."""
    import rasterio.shutil

    target = Path(target)
    tmp = _temporary_beside(target, ".png.part")
    try:
        with _quiet_env():
            rasterio.shutil.copy(source, tmp, driver="PNG", ZLEVEL=3)
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


# ----------------------------------------------------------------------------- reading


def _open(path: Path) -> Any:
    import rasterio
    from rasterio.errors import RasterioIOError

    if not path.is_file():
        raise MissingFileError(path, "GeoTIFF")
    try:
        return rasterio.open(path)
    except RasterioIOError as exc:
        raise FormatError(f"{path}: not a readable GeoTIFF ({exc})") from None


def read_geotiff_georef(path: str | os.PathLike[str]) -> MapGeoref:
    """The map grid a GeoTIFF declares: it must be north-up in EPSG:3857 (or EPSG:4326)."""
    path = Path(path)
    with _quiet_env(), _open(path) as dataset:
        crs, transform = dataset.crs, dataset.transform
        width, height = dataset.width, dataset.height
    if crs is None:
        raise GeoreferenceError(f"{path}: the GeoTIFF has no CRS")
    epsg = crs.to_epsg()
    if epsg not in (3857, 4326):
        raise GeoreferenceError(
            f"{path}: CRS {crs.to_string()} is not EPSG:3857; import it with "
            "'mafs tiles --from-geotiff' to reproject it"
        )
    if transform.b != 0 or transform.d != 0 or transform.a <= 0 or transform.e >= 0:
        raise GeoreferenceError(f"{path}: the GeoTIFF is not north-up ({transform})")
    left, top = transform.c, transform.f
    right, bottom = left + transform.a * width, top + transform.e * height
    if epsg == 3857:
        return MapGeoref(width, height, Bounds.from_mercator(left, bottom, right, top))
    return MapGeoref(width, height, Bounds(left, bottom, right, top), "EPSG:4326")


def read_geotiff_pixels(path: str | os.PathLike[str]) -> NDArray[np.generic]:
    """All pixels of a GeoTIFF as (H, W) (one band) or (H, W, C)."""
    path = Path(path)
    with _quiet_env(), _open(path) as dataset:
        data = dataset.read()
    return data[0] if data.shape[0] == 1 else np.moveaxis(data, 0, 2)


def georefs_agree(a: MapGeoref, b: MapGeoref, tolerance_px: float = 0.01) -> str | None:
    """``None`` when two grids are the same (size, CRS, bounds within ``tolerance_px``),
    else what differs."""
    if (a.width, a.height) != (b.width, b.height):
        return f"size {a.width}x{a.height} differs from {b.width}x{b.height}"
    if a.crs != b.crs:
        return f"CRS {a.crs} differs from {b.crs}"
    for name, lon, lat in (
        ("north-west corner", a.bounds.west, a.bounds.north),
        ("south-east corner", a.bounds.east, a.bounds.south),
    ):
        col, row = b.lonlat_to_pixel(lon=lon, lat=lat)
        expected = (0.0, 0.0) if name.startswith("north") else (a.width, a.height)
        off = math.hypot(float(col) - expected[0], float(row) - expected[1])
        if off > tolerance_px:
            return f"bounds differ: {name} is {off:.3f} px off"
    return None


# ----------------------------------------------------------------------------- imports


@dataclass(frozen=True)
class Raster:
    """Pixels on a map grid: ``pixels`` (H, W) or (H, W, C) in the source's dtype."""

    pixels: NDArray[np.generic]
    georef: MapGeoref
    nodata: NDArray[np.bool_] | None = None
    """(H, W) True where no source pixel landed (outside the source footprint)."""


def mercator_grid_for(
    bounds_3857: tuple[float, float, float, float], ground_resolution_m: float
) -> MapGeoref:
    """A north-up EPSG:3857 grid covering (left, bottom, right, top) metres at a ground
    resolution (metres per pixel at the centre latitude)."""
    left, bottom, right, top = bounds_3857
    _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
    res = ground_resolution_m / float(ground_scale(lat))
    width = max(1, math.ceil((right - left) / res - 1e-9))
    height = max(1, math.ceil((top - bottom) / res - 1e-9))
    if not (left >= -ORIGIN_SHIFT_M and right <= ORIGIN_SHIFT_M):
        raise GeoreferenceError("raster extends past the Web Mercator square")
    west, north = mercator_to_lonlat(left, top)
    east, south = mercator_to_lonlat(left + width * res, top - height * res)
    return MapGeoref(width, height, Bounds(float(west), float(south), float(east), float(north)))


def reproject_to_mercator(
    path: str | os.PathLike[str],
    ground_resolution_m: float | None = None,
    resampling: str = "bilinear",
    crs_from: str | os.PathLike[str] | None = None,
) -> Raster:
    """Reproject a georeferenced raster (any CRS) onto a north-up EPSG:3857 grid.

    ``ground_resolution_m``: true ground metres per pixel at the centre of the result
    (default: the source's own resolution, as GDAL estimates it). ``crs_from``: take the
    CRS and transform from another file with the same pixel grid (e.g. a mask written
    without a georeference). ``resampling``: ``nearest`` for class ids and masks.
    """
    from rasterio.crs import CRS
    from rasterio.enums import Resampling
    from rasterio.warp import calculate_default_transform, reproject, transform_bounds

    path = Path(path)
    with _quiet_env(), _open(path) as dataset:
        data = dataset.read()
        crs, transform = dataset.crs, dataset.transform
        nodata = dataset.nodata
        if crs_from is not None:
            with _open(Path(crs_from)) as reference:
                if (reference.width, reference.height) != (dataset.width, dataset.height):
                    raise GeoreferenceError(
                        f"{path}: size differs from the georeference source {crs_from}"
                    )
                crs, transform = reference.crs, reference.transform
        if crs is None:
            raise GeoreferenceError(
                f"{path}: the raster has no CRS; give an orthophoto with its georeference "
                "(or place the image with --from-corners)"
            )
        dst_crs = CRS.from_epsg(3857)
        height, width = data.shape[1:]
        left, bottom, right, top = transform_bounds(
            crs, dst_crs, *_pixel_bounds(transform, width, height), densify_pts=21
        )
        if ground_resolution_m is None:
            default, _w, _h = calculate_default_transform(
                crs, dst_crs, width, height, *_pixel_bounds(transform, width, height)
            )
            _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
            ground_resolution_m = float(default.a) * float(ground_scale(lat))
        if not (ground_resolution_m > 0 and math.isfinite(ground_resolution_m)):
            raise InputError(f"ground resolution must be positive, got {ground_resolution_m}")
        georef = mercator_grid_for((left, bottom, right, top), ground_resolution_m)
        out = np.zeros((data.shape[0], georef.height, georef.width), dtype=data.dtype)
        covered = np.zeros((georef.height, georef.width), dtype=np.uint8)
        method = Resampling[resampling]
        reproject(
            data, out, src_transform=transform, src_crs=crs, src_nodata=nodata,
            dst_transform=map_transform(georef), dst_crs=dst_crs, dst_nodata=0,
            resampling=method,
        )  # fmt: skip
        reproject(
            np.ones((height, width), dtype=np.uint8), covered, src_transform=transform,
            src_crs=crs, dst_transform=map_transform(georef), dst_crs=dst_crs, dst_nodata=0,
            resampling=Resampling.nearest,
        )  # fmt: skip
    pixels = out[0] if out.shape[0] == 1 else np.moveaxis(out, 0, 2)
    return Raster(pixels, georef, covered == 0)


def _pixel_bounds(transform: Affine, width: int, height: int) -> tuple[float, float, float, float]:
    corners = [transform @ (c, r) for c in (0, width) for r in (0, height)]
    xs = [x for x, _ in corners]
    ys = [y for _, y in corners]
    return min(xs), min(ys), max(xs), max(ys)


@dataclass(frozen=True)
class Corners:
    """Lat/lon of an image's corners. Two corners (top-left, bottom-right): a north-up
    image; four (top-left, top-right, bottom-right, bottom-left): any orientation."""

    points: tuple[tuple[float, float], ...]
    """(lat, lon) pairs, degrees."""

    def __post_init__(self) -> None:
        if len(self.points) not in (2, 4):
            raise InputError(f"--corners needs 2 or 4 lat,lon pairs, got {len(self.points)}")
        for lat, lon in self.points:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(lat + lon)):
                raise GeoreferenceError(f"--corners: lat={lat} lon={lon} outside the globe")

    @classmethod
    def parse(cls, text: str) -> Corners:
        try:
            values = [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
        except ValueError:
            raise InputError(f"--corners {text!r}: expected comma-separated numbers") from None
        if len(values) not in (4, 8):
            raise InputError(
                f"--corners {text!r}: give TL_LAT,TL_LON,BR_LAT,BR_LON or four lat,lon pairs "
                "(top-left, top-right, bottom-right, bottom-left)"
            )
        return cls(tuple((values[i], values[i + 1]) for i in range(0, len(values), 2)))


def place_by_corners(
    image: NDArray[np.uint8],
    corners: Corners,
    ground_resolution_m: float | None = None,
) -> Raster:
    """Georeference an image by the lat/lon of its corners.

    Two corners: the image is taken as north-up and uniform in Web Mercator between them
    (no resampling unless ``ground_resolution_m`` is given). Four corners: the image is
    warped onto a north-up EPSG:3857 grid through the projective map of the corners.
    """
    import cv2

    height, width = image.shape[:2]
    if len(corners.points) == 2:
        (lat0, lon0), (lat1, lon1) = corners.points
        try:
            bounds = Bounds(lon0, lat1, lon1, lat0)
        except GeoreferenceError as exc:
            raise GeoreferenceError(
                f"--corners: top-left must lie north-west of bottom-right ({exc})"
            ) from None
        if ground_resolution_m is None:
            return Raster(image, MapGeoref(width, height, bounds))
        quad = [(lat0, lon0), (lat0, lon1), (lat1, lon1), (lat1, lon0)]
    else:
        quad = list(corners.points)
    xs, ys = lonlat_to_mercator([p[1] for p in quad], [p[0] for p in quad])
    left, right = float(xs.min()), float(xs.max())
    bottom, top = float(ys.min()), float(ys.max())
    if ground_resolution_m is None:
        _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
        side_px = math.hypot(float(xs[1] - xs[0]), float(ys[1] - ys[0])) / width
        ground_resolution_m = side_px * float(ground_scale(lat))
    georef = mercator_grid_for(
        (float(left), float(bottom), float(right), float(top)), ground_resolution_m
    )
    # Corner points of the outer pixel edges -> output pixel coordinates.
    src = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=np.float32)
    lon, lat = mercator_to_lonlat(xs, ys)
    col, row = georef.lonlat_to_pixel(lon=lon, lat=lat)
    dst = np.stack([col, row], axis=1).astype(np.float32)
    if abs(cv2.contourArea(dst)) < 1:
        raise GeoreferenceError("--corners: the four corners enclose no area")
    matrix = cv2.getPerspectiveTransform(src, dst)
    # warpPerspective maps pixel centres: shift by half a pixel on both sides.
    shift_in = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    shift_out = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])
    m = shift_out @ matrix @ shift_in
    size = (georef.width, georef.height)
    warped = cv2.warpPerspective(image, m, size, flags=cv2.INTER_LINEAR, borderValue=0)
    covered = cv2.warpPerspective(
        np.full((height, width), 255, np.uint8), m, size, flags=cv2.INTER_NEAREST, borderValue=0
    )
    return Raster(warped, georef, covered == 0)
