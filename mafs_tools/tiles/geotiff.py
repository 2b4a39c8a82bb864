"""GeoTIFF I/O for maps (rasterio): write a map raster with its georeference, read the
georeference back, reproject an orthophoto to EPSG:3857 and place an image by its corners.

Map GeoTIFFs are tiled (256 x 256 blocks), DEFLATE-compressed with a horizontal predictor,
and carry the map's CRS (EPSG:3857, or EPSG:4326 for legacy ``detail.txt`` maps); with
``cog=True`` they are Cloud-Optimised GeoTIFFs (GDAL's COG driver: overviews, ordered
blocks). Every writer is atomic: GDAL writes into a private (0700) folder created beside the
target, so no planted link can redirect it, and the finished file gets the permissions of
a plain new file (0666 less the umask) and is renamed into place. A write that fails (a full
disk) is an :class:`~mafs_tools.errors.OutputError` and leaves nothing behind.

Imports read nothing before their checks: a non-image pixel type, a degenerate
geotransform or more pixels than ``MAFS_MAX_IMAGE_PIXELS`` (the source's or the result's)
is refused first. NaN, infinite and nodata pixels are nodata in the result.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.atomic import default_file_mode
from mafs_tools.dataset.labels import check_image_pixels, max_image_pixels
from mafs_tools.errors import (
    FormatError,
    GeoreferenceError,
    InputError,
    MissingFileError,
    OutputError,
)
from mafs_tools.geo import (
    ORIGIN_SHIFT_M,
    Bounds,
    MapGeoref,
    ground_scale,
    lonlat_to_mercator,
    mercator_to_lonlat,
)
from mafs_tools.resources import ResourceLimitError

if TYPE_CHECKING:
    from rasterio.io import DatasetWriter
    from rasterio.transform import Affine

BLOCK_PX = 256
"""Block (internal tile) size of the GeoTIFFs written here."""

DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
"""``errno`` values of a write the file system cannot take (full, over quota, too large)."""

NEARLY_FULL_BYTES = 4 << 20
"""A GDAL write that fails with less free space than this (4 MiB) failed for want of it."""

_DISK_FULL_TEXT = {
    "no space left": "no space left on the device",
    "disk quota": "over the disk quota",
    "file too large": "the file is over the file system's (or the process's) size limit",
}


def _quiet_env() -> Any:
    """A rasterio environment that writes no ``.aux.xml`` side files."""
    import rasterio

    return rasterio.Env(GDAL_PAM_ENABLED="NO", CPL_LOG_ERRORS="OFF")


@contextlib.contextmanager
def _c_stderr_to(sink: list[str]) -> Iterator[None]:
    """Collect what C code writes to the process's stderr (fd 2) during the block into
    ``sink`` instead of the terminal.

    libtiff prints some I/O errors ("_tiffWriteProc: No space left on device.") straight to
    fd 2 and tells GDAL only "Write error": the exception GDAL raises is what the user gets,
    as one line, with the reason read from here. Only for blocks that show no progress bar."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no stderr to protect
        yield
        return
    with contextlib.ExitStack() as stack:
        try:
            captured = stack.enter_context(tempfile.TemporaryFile())
        except OSError:  # no room even for that: discard
            captured = stack.enter_context(open(os.devnull, "w+b"))
        try:
            os.dup2(captured.fileno(), 2)
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            sink.append(captured.read(1 << 16).decode("utf-8", "replace"))


def _c_stderr_quiet() -> contextlib.AbstractContextManager[None]:
    """Discard what C code writes to fd 2 during the block (see :func:`_c_stderr_to`)."""
    return _c_stderr_to([])


def gdal_messages(exc: BaseException) -> list[str]:
    """The messages of a GDAL/rasterio error and of the errors it was raised from."""
    messages: list[str] = []
    seen: BaseException | None = exc
    while seen is not None and len(messages) < 8:
        text = " ".join(str(seen).split())
        if text and "see previous exception" not in text.lower() and text not in messages:
            messages.append(text)
        seen = seen.__cause__ or seen.__context__
    return messages or [type(exc).__name__]


def disk_full_reason(exc: BaseException) -> str | None:
    """Why a write failed when the file system could not take it, else None."""
    if isinstance(exc, OutputError):
        return exc.reason
    text = " ".join(gdal_messages(exc)).lower()
    reason = next((reason for key, reason in _DISK_FULL_TEXT.items() if key in text), None)
    if reason is None and isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:
        return os.strerror(exc.errno)
    return reason


def _gdal_errors() -> tuple[type[BaseException], ...]:
    from rasterio._err import CPLE_BaseError
    from rasterio.errors import RasterioError

    return (RasterioError, CPLE_BaseError)


def _over_size_limit(folder: Path) -> bool:
    """Whether a file in ``folder`` reached the process's file-size limit (RLIMIT_FSIZE)."""
    try:
        import resource
    except ImportError:  # not on this platform
        return False
    soft, _hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft == resource.RLIM_INFINITY:
        return False
    return any(p.stat().st_size >= soft for p in folder.iterdir() if p.is_file())


@dataclass(frozen=True)
class _GdalOutput:
    """Where GDAL writes ``target`` (``path``, in a private folder), and what the C
    libraries printed to stderr meanwhile."""

    target: Path
    path: Path
    printed: list[str]

    def quiet(self) -> contextlib.AbstractContextManager[None]:
        """A block whose C stderr output goes to ``printed``."""
        return _c_stderr_to(self.printed)

    def full_disk(self, exc: BaseException) -> str | None:
        """Why the write failed if the file system could not take it (the error, what the
        C libraries printed, the free space or the file-size limit say so), else None."""
        reason = disk_full_reason(exc)
        if reason is not None or not isinstance(exc, _gdal_errors()):
            return reason
        text = "".join(self.printed).lower()
        reason = next((reason for key, reason in _DISK_FULL_TEXT.items() if key in text), None)
        if reason is None and shutil.disk_usage(self.target.parent).free < NEARLY_FULL_BYTES:
            reason = _DISK_FULL_TEXT["no space left"]
        if reason is None and _over_size_limit(self.path.parent):
            reason = _DISK_FULL_TEXT["file too large"]
        return reason

    def error(self, exc: BaseException) -> OutputError | None:
        """The :class:`OutputError` a failed write is, or None to re-raise ``exc`` as it
        is (an input error, an interrupt, an unforeseen error)."""
        from mafs_tools.errors import MafsError

        if isinstance(exc, MafsError) or not isinstance(exc, Exception):
            return None
        reason = self.full_disk(exc)
        if reason is None and isinstance(exc, _gdal_errors()):
            reason = gdal_messages(exc)[-1]
        return None if reason is None else OutputError(self.target, reason)


class _QuietWriter:
    """A rasterio dataset whose ``write`` calls print nothing to stderr (what libtiff
    prints goes to the :class:`_GdalOutput`): the block around it may show progress."""

    def __init__(self, dataset: Any, output: _GdalOutput) -> None:
        self._dataset = dataset
        self._output = output

    def write(self, *args: Any, **kwargs: Any) -> Any:
        with self._output.quiet():
            return self._dataset.write(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._dataset, name)


@contextlib.contextmanager
def _written_by_gdal(target: Path) -> Iterator[_GdalOutput]:
    """A path for GDAL to write ``target`` at: inside a fresh private folder beside it. On
    success the file gets plain permissions and replaces ``target``; a failed write is an
    :class:`OutputError` naming ``target``. Nothing is left behind either way."""
    target.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent))
    output = _GdalOutput(target, folder / target.name, [])
    try:
        yield output
        os.chmod(output.path, default_file_mode())
        os.replace(output.path, target)
    except BaseException as exc:
        error = output.error(exc)
        if error is None:
            raise
        raise error from None
    finally:
        shutil.rmtree(folder, ignore_errors=True)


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
    the ``with`` block ends without an error (the block may show a progress bar)."""
    import rasterio
    import rasterio.shutil

    target = Path(path)
    with _written_by_gdal(target) as output, _quiet_env():
        tmp = output.path
        plain = tmp.with_name(f"plain-{tmp.name}") if cog else tmp
        with output.quiet():
            dataset = rasterio.open(plain, "w", **_profile(georef, bands, dtype))
        try:
            yield _QuietWriter(dataset, output)
        finally:
            with output.quiet():
                dataset.close()
        if cog:
            with output.quiet():
                rasterio.shutil.copy(
                    plain, tmp, driver="COG", COMPRESS="DEFLATE", PREDICTOR="YES",
                    BLOCKSIZE=BLOCK_PX, OVERVIEWS="AUTO", BIGTIFF="IF_SAFER",
                )  # fmt: skip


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
    writer = open_geotiff_writer(path, georef, bands, str(array.dtype), cog)
    with writer as dataset, _c_stderr_quiet():
        if array.ndim == 2:
            dataset.write(array, 1)
        else:
            dataset.write(np.moveaxis(array, 2, 0))
    return Path(path)


def geotiff_to_png(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Copy a uint8 GeoTIFF to a plain PNG, streaming (GDAL's PNG driver), atomically. A
    source that cannot be read to its end is a :class:`FormatError` naming it."""
    import rasterio.shutil

    target = Path(target)
    with _written_by_gdal(target) as output, _quiet_env():
        try:
            with output.quiet():
                rasterio.shutil.copy(source, output.path, driver="PNG", ZLEVEL=3)
        except _gdal_errors() as exc:
            written = any("write" in m.lower() for m in gdal_messages(exc))
            if written or output.full_disk(exc) is not None:
                raise
            raise FormatError(
                f"{source}: cannot read its pixels to the end ({gdal_messages(exc)[-1]}): "
                "the GeoTIFF is truncated or corrupt"
            ) from None
    return target


# ----------------------------------------------------------------------------- reading


def _open(path: Path) -> Any:
    import rasterio
    from rasterio.errors import RasterioIOError

    if not path.is_file():
        raise MissingFileError(path, "GeoTIFF")
    try:
        with _c_stderr_quiet():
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
    if transform.b != 0 or transform.d != 0 or not transform.a > 0 or not transform.e < 0:
        raise GeoreferenceError(f"{path}: the GeoTIFF is not north-up ({transform})")
    left, top = transform.c, transform.f
    right, bottom = left + transform.a * width, top + transform.e * height
    if not all(math.isfinite(v) for v in (left, top, right, bottom)):
        raise GeoreferenceError(f"{path}: the geotransform is not finite ({transform})")
    if epsg == 3857:
        return MapGeoref(width, height, Bounds.from_mercator(left, bottom, right, top))
    return MapGeoref(width, height, Bounds(left, bottom, right, top), "EPSG:4326")


def check_map_geotiff(path: str | os.PathLike[str]) -> None:
    """Refuse a map GeoTIFF (``img.tif``) that is not 8-bit grey, RGB or RGBA, or that has
    more pixels than ``MAFS_MAX_IMAGE_PIXELS``; reads the header only."""
    path = Path(path)
    with _quiet_env(), _open(path) as dataset:
        dtypes, count = set(dataset.dtypes), dataset.count
        size = (dataset.width, dataset.height)
    if dtypes != {"uint8"} or count not in (1, 3, 4):
        raise InputError(
            f"{path}: a map image must be 8-bit grey, RGB or RGBA (got {count} bands of "
            f"{', '.join(sorted(dtypes))}); import it with --from-geotiff"
        )
    check_image_pixels(path, size)


def read_geotiff_pixels(path: str | os.PathLike[str]) -> NDArray[np.generic]:
    """All pixels of a GeoTIFF as (H, W) (one band) or (H, W, C)."""
    path = Path(path)
    with _quiet_env(), _open(path) as dataset:
        check_image_pixels(path, (dataset.width, dataset.height))
        data = _read_bands(path, dataset)
    return data[0] if data.shape[0] == 1 else np.moveaxis(data, 0, 2)


def _read_bands(path: Path, dataset: Any) -> NDArray[np.generic]:
    """(C, H, W) pixels of an open dataset; a read that fails is a FormatError."""
    try:
        with _c_stderr_quiet():
            return dataset.read()
    except _gdal_errors() as exc:
        raise FormatError(
            f"{path}: cannot read its pixels ({gdal_messages(exc)[-1]}): the GeoTIFF is "
            "truncated or corrupt"
        ) from None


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
    """(H, W) True where no valid source pixel landed: outside the source's footprint, or
    where the source held NaN, an infinity or its nodata value."""


def check_grid_pixels(width: float, height: float, what: str) -> None:
    """Refuse (:class:`ResourceLimitError`) a result grid of ``width`` x ``height`` pixels
    over ``MAFS_MAX_IMAGE_PIXELS``, before anything is allocated."""
    limit = max_image_pixels()
    if width * height > limit:
        raise ResourceLimitError(
            f"{what}: the map would be {width:.0f}x{height:.0f} px "
            f"({width * height / 1e6:.0f} Mpx), over the image limit of {limit / 1e6:.0f} Mpx; "
            "choose a coarser --resolution or a smaller area, or set MAFS_MAX_IMAGE_PIXELS "
            "to raise the limit"
        )


def mercator_grid_for(
    bounds_3857: tuple[float, float, float, float],
    ground_resolution_m: float,
    what: str = "the map",
) -> MapGeoref:
    """A north-up EPSG:3857 grid covering (left, bottom, right, top) metres at a ground
    resolution (metres per pixel at the centre latitude). ``what`` names the source in
    errors: a resolution that is not positive, or a grid over the pixel limit."""
    if not (ground_resolution_m > 0 and math.isfinite(ground_resolution_m)):
        raise InputError(f"{what}: ground resolution must be positive, got {ground_resolution_m}")
    left, bottom, right, top = bounds_3857
    if not (-ORIGIN_SHIFT_M <= left < right <= ORIGIN_SHIFT_M and bottom < top):
        raise GeoreferenceError(f"{what}: the raster extends past the Web Mercator square")
    _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
    res = ground_resolution_m / float(ground_scale(lat))
    columns, rows = (right - left) / res, (top - bottom) / res
    check_grid_pixels(columns, rows, what)
    width = max(1, math.ceil(columns - 1e-9))
    height = max(1, math.ceil(rows - 1e-9))
    return MapGeoref(
        width, height, Bounds.from_mercator(left, top - height * res, left + width * res, top)
    )


def _is_image_dtype(name: str) -> bool:
    """Integers and floats are imagery; complex numbers (radar phase) are not."""
    try:
        return np.dtype(name).kind in "uif"
    except TypeError:  # GDAL-only types such as complex_int16
        return False


def _check_importable(path: Path, dataset: Any, transform: Affine) -> None:
    """Refuse before reading: a pixel type that is not imagery, more pixels than the
    limit, a geotransform that maps pixels to no area."""
    foreign = sorted({d for d in dataset.dtypes if not _is_image_dtype(d)})
    if foreign:
        raise FormatError(
            f"{path}: pixels of type {', '.join(foreign)} are not imagery: give an orthophoto "
            "of integers or floats"
        )
    check_image_pixels(path, (dataset.width, dataset.height))
    if not all(math.isfinite(v) for v in tuple(transform)[:6]) or transform.is_degenerate:
        raise GeoreferenceError(
            f"{path}: the geotransform {tuple(transform)[:6]} is degenerate (its pixels have "
            "no area): the GeoTIFF's georeference is broken"
        )


def valid_pixels(data: NDArray[np.generic], nodata: float | None) -> NDArray[np.bool_]:
    """(H, W) True where every band of (C, H, W) ``data`` holds a value: no NaN or
    infinity, and not all bands equal to the declared ``nodata``."""
    valid = np.ones(data.shape[1:], dtype=bool)
    if data.dtype.kind == "f":
        valid &= np.isfinite(data).all(axis=0)
    if nodata is not None and math.isfinite(nodata):
        valid &= ~(data == nodata).all(axis=0)
    return valid


@dataclass(frozen=True)
class _Source:
    """An orthophoto read for import: (C, H, W) pixels, which are valid, where they lie."""

    data: NDArray[np.generic]
    valid: NDArray[np.bool_]
    crs: Any
    transform: Affine
    nodata: float | None


def _read_source(path: Path, crs_from: str | os.PathLike[str] | None) -> _Source:
    """Check then read an orthophoto (its CRS and transform from ``crs_from`` if given)."""
    with _quiet_env(), _open(path) as dataset:
        crs, transform = dataset.crs, dataset.transform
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
        _check_importable(path, dataset, transform)
        data, nodata = _read_bands(path, dataset), dataset.nodata
    valid = valid_pixels(data, nodata)
    if not valid.any():
        what = "NaN or infinite" if nodata is None else f"NaN, infinite or {nodata:g} (nodata)"
        raise InputError(f"{path}: no valid pixels (every pixel is {what}): nothing to import")
    if data.dtype.kind == "f":
        data[:, ~valid] = np.nan  # GDAL leaves NaN (the nodata) out of every resampling
    return _Source(data, valid, crs, transform, nodata)


def _mercator_grid_of(path: Path, source: _Source, ground_resolution_m: float | None) -> MapGeoref:
    """The EPSG:3857 grid covering ``source`` at a ground resolution (default: its own)."""
    from rasterio.crs import CRS
    from rasterio.warp import calculate_default_transform, transform_bounds

    dst_crs = CRS.from_epsg(3857)
    height, width = source.data.shape[1:]
    extent = _pixel_bounds(source.transform, width, height)
    try:
        left, bottom, right, top = transform_bounds(source.crs, dst_crs, *extent, densify_pts=21)
        if ground_resolution_m is None:
            default, _w, _h = calculate_default_transform(
                source.crs, dst_crs, width, height, *extent
            )
            _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
            ground_resolution_m = float(default.a) * float(ground_scale(lat))
    except _gdal_errors() as exc:
        raise GeoreferenceError(
            f"{path}: cannot map its extent to Web Mercator ({gdal_messages(exc)[-1]})"
        ) from None
    if not all(math.isfinite(v) for v in (left, bottom, right, top)):
        raise GeoreferenceError(f"{path}: its extent has no place in Web Mercator")
    return mercator_grid_for((left, bottom, right, top), ground_resolution_m, str(path))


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
    without a georeference). ``resampling``: ``nearest`` for class ids and masks. NaN,
    infinite and nodata source pixels are nodata in the result (``Raster.nodata``).
    """
    from rasterio.crs import CRS
    from rasterio.enums import Resampling
    from rasterio.warp import reproject

    path = Path(path)
    source = _read_source(path, crs_from)
    georef = _mercator_grid_of(path, source, ground_resolution_m)
    is_float = source.data.dtype.kind == "f"
    fill = np.nan if is_float else 0
    shape = (georef.height, georef.width)
    out = np.full((source.data.shape[0], *shape), fill, dtype=source.data.dtype)
    covered = np.zeros(shape, dtype=np.uint8)
    where = {"src_transform": source.transform, "src_crs": source.crs,
             "dst_transform": map_transform(georef), "dst_crs": CRS.from_epsg(3857)}  # fmt: skip
    with _quiet_env(), _c_stderr_quiet():
        reproject(
            source.data, out, src_nodata=np.nan if is_float else source.nodata,
            dst_nodata=fill, resampling=Resampling[resampling], **where,
        )  # fmt: skip
        reproject(
            source.valid.astype(np.uint8), covered, src_nodata=0, dst_nodata=0,
            resampling=Resampling.nearest, **where,
        )  # fmt: skip
    nodata = covered == 0
    if is_float:
        nodata |= ~np.isfinite(out).all(axis=0)
    if nodata.all():
        raise InputError(f"{path}: no valid pixels land on the map: nothing to import")
    pixels = out[0] if out.shape[0] == 1 else np.moveaxis(out, 0, 2)
    return Raster(pixels, georef, nodata)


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


def _quad_area_m2(xs: NDArray[np.float64], ys: NDArray[np.float64]) -> float:
    """Area of the quadrilateral (x, y) in square Web Mercator metres (shoelace)."""
    return 0.5 * abs(float(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1))))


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
    if _quad_area_m2(xs, ys) < 1e-6:
        raise GeoreferenceError(
            "--corners: the four corners enclose no area (they coincide or lie on a line)"
        )
    left, right = float(xs.min()), float(xs.max())
    bottom, top = float(ys.min()), float(ys.max())
    if ground_resolution_m is None:
        _, lat = mercator_to_lonlat((left + right) / 2, (bottom + top) / 2)
        side_px = math.hypot(float(xs[1] - xs[0]), float(ys[1] - ys[0])) / width
        if not side_px > 0:
            raise GeoreferenceError("--corners: the top-left and top-right corners coincide")
        ground_resolution_m = side_px * float(ground_scale(lat))
    georef = mercator_grid_for((left, bottom, right, top), ground_resolution_m, "--corners")
    return _warp_onto(image, xs, ys, georef)


def _warp_onto(
    image: NDArray[np.uint8], xs: NDArray[np.float64], ys: NDArray[np.float64], georef: MapGeoref
) -> Raster:
    """Warp ``image`` so its corners land on the Web Mercator points (xs, ys) of ``georef``."""
    import cv2

    height, width = image.shape[:2]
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
