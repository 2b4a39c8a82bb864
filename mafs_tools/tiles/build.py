"""Build a ``map/`` directory from tiles, an orthophoto, a corner-placed image, or complete
one that holds only a georeferenced ``img.tif``.

Every builder goes through :func:`map_output`: ``--out`` may not be, hold or lie inside an
input; nothing there is replaced without ``force``; label files (``mafs segment``'s,
``mafs osm``'s) are never deleted, only kept where the new grid is the old one. One writer
at a time holds the output's lock; the files are written into a staging folder beside
``--out`` and moved in at the end (``map.json`` last), so an interrupted or failed run
(a full disk included) leaves nothing half-written there, and the staging folder a killed
run leaves is removed by the next run.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.guard import (
    check_output_apart,
    make_staging_folder,
    output_lock,
    remove_abandoned_staging,
)
from mafs_tools.dataset.layout import (
    MAP_IMAGERY_FILES,
    MAP_JSON,
    MAP_LABEL_FILES,
    MapLayout,
    RouteLayout,
)
from mafs_tools.dataset.mapmeta import MapInfo, read_map_json
from mafs_tools.dataset.route import write_map_dir
from mafs_tools.errors import (
    DatasetError,
    GeoreferenceError,
    InputError,
    MissingFileError,
    OutputError,
)
from mafs_tools.geo import MAX_MERCATOR_LAT, Bounds, MapGeoref, Tile, offsets_to_lonlat
from mafs_tools.tiles.download import DownloadConfig, TileCache, TileDownloader
from mafs_tools.tiles.geotiff import (
    Raster,
    check_map_geotiff,
    disk_full_reason,
    georefs_agree,
    geotiff_to_png,
    read_geotiff_georef,
    write_geotiff,
)
from mafs_tools.tiles.sources import UrlTemplate, public_url
from mafs_tools.tiles.stitch import (
    DEFAULT_MAX_TILES,
    MosaicPlan,
    StitchResult,
    detect_tile_size,
    stitch_to_geotiff,
)
from mafs_tools.tiles.tileimage import TILE_SIZES

MAP_FILES = MAP_IMAGERY_FILES
"""The files ``mafs tiles`` writes into a map directory (``force`` replaces them)."""
LABEL_FILES = MAP_LABEL_FILES
"""Files other commands derive from a map's grid (``mafs segment``, ``mafs osm``). ``mafs
tiles`` never deletes them: a rebuild keeps them where the grid stays the same and is
refused where it changes."""
FLAT_BAND_VALUE = 128
"""What a band holding a single value stretches to (mid grey): it has no contrast."""
MAX_ZOOM = 22
MAX_LISTED = 10


def tile_name(tile: Tile) -> str:
    return f"{tile.z}/{tile.x}/{tile.y}"


def check_coverage_box(bounds: Bounds) -> Bounds:
    """``bounds`` if Web Mercator can map it (|lat| <= 85.0511), else a GeoreferenceError."""
    if bounds.south < -MAX_MERCATOR_LAT or bounds.north > MAX_MERCATOR_LAT:
        raise GeoreferenceError(
            f"box latitude {bounds.south}..{bounds.north} outside Web Mercator's range "
            f"(+-{MAX_MERCATOR_LAT:.4f} degrees)"
        )
    return bounds


def box_around(lat: float, lon: float, width_m: float, height_m: float) -> Bounds:
    """A box of ``width_m`` x ``height_m`` ground metres centred on a point."""
    if not (width_m > 0 and height_m > 0):
        raise InputError(f"box size must be positive, got {width_m} x {height_m} m")
    (west, east), (south, north) = offsets_to_lonlat(
        [-width_m / 2, width_m / 2], [-height_m / 2, height_m / 2], lon0=lon, lat0=lat
    )
    return check_coverage_box(Bounds(float(west), float(south), float(east), float(north)))


def route_coverage(route_dir: Path, margin_m: float | None = None) -> Bounds:
    """The box around a route's track, plus ``margin_m`` (default: half the diagonal of the
    camera footprint at the highest altitude flown, so every frame lies on the map)."""
    from mafs_tools.dataset import read_camera_json, read_gps_txt, read_telemetry_csv

    layout = RouteLayout.at(route_dir)
    route = layout.route_dir
    if layout.telemetry_csv.is_file():
        frames = read_telemetry_csv(layout.telemetry_csv)
    elif layout.gps_txt.is_file():
        frames = read_gps_txt(layout.gps_txt)
    else:
        raise MissingFileError(
            layout.telemetry_csv, "telemetry (route/telemetry.csv or legacy gps.txt)"
        )
    ok = np.isfinite(frames.lat) & np.isfinite(frames.lon)
    if not ok.any():
        raise DatasetError(f"{route}: the telemetry has no finite positions")
    if margin_m is None:
        camera_path = layout.camera_json
        if not camera_path.is_file():
            raise MissingFileError(camera_path, "camera.json (or give --margin METRES)")
        camera = read_camera_json(camera_path)
        alt = np.asarray(frames.alt_m, dtype=np.float64)[ok]
        if not np.isfinite(alt).any():
            raise DatasetError(f"{route}: no finite altitude to size the margin; give --margin")
        width_m, height_m = camera.footprint_m(float(np.nanmax(alt)))
        margin_m = 0.5 * math.hypot(float(width_m), float(height_m))
    lat, lon = frames.lat[ok], frames.lon[ok]
    lat0, lon0 = float(np.mean(lat)), float(np.mean(lon))
    (west, east), _ = offsets_to_lonlat(
        [-margin_m, margin_m], [0, 0], lon0=float(lon.min()), lat0=lat0
    )
    east = float(offsets_to_lonlat(margin_m, 0, lon0=float(lon.max()), lat0=lat0)[0])
    _, (south, north) = offsets_to_lonlat(
        [0, 0], [-margin_m, margin_m], lon0=lon0, lat0=float(lat.min())
    )
    north = float(offsets_to_lonlat(0, margin_m, lon0=lon0, lat0=float(lat.max()))[1])
    return check_coverage_box(Bounds(float(west), float(south), east, north))


def public_source_name(spec: str) -> str:
    """A source as recorded in ``map.json`` and errors: URLs lose their credentials and
    query (passwords and API keys live there)."""
    if spec.startswith(("http://", "https://")):
        return public_url(spec)
    return Path(spec).name


def list_tiles(missing: dict[Tile, str]) -> str:
    names = [
        f"{tile_name(t)} ({why})"
        for t, why in sorted(missing.items(), key=lambda i: (i[0].y, i[0].x))
    ]
    more = f" and {len(names) - MAX_LISTED} more" if len(names) > MAX_LISTED else ""
    return ", ".join(names[:MAX_LISTED]) + more


# ----------------------------------------------------------------------------- staging


def _present(out: Path, names: Sequence[str]) -> list[str]:
    return [n for n in names if os.path.lexists(out / n)]


def _previous_grid(out: Path) -> MapGeoref | None:
    """The grid of the map already in ``out`` (its ``map.json``), None if none is readable."""
    try:
        path = MapLayout(out).map_json
        return read_map_json(path).georef if path.is_file() else None
    except (InputError, OSError):
        return None


def check_out_dir(out: Path, force: bool, inputs: Sequence[Path] = ()) -> None:
    """Refuse before any work: ``out`` onto, around or inside one of ``inputs``; ``out``
    a file; map or label files there without ``force``; with ``force``, label files and no
    ``map.json`` to tell their grid."""
    check_output_apart(out, inputs)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    existing = _present(out, (*MAP_FILES, *LABEL_FILES))
    if existing and not force:
        raise InputError(
            f"--out {out}: already holds {', '.join(existing)}; pass --force to replace the "
            "map (label files are never deleted: they are kept where the grid stays the same)"
        )
    check_labels_fit(out, None)


def check_labels_fit(out: Path, georef: MapGeoref | None) -> None:
    """Refuse to rebuild ``out`` on ``georef`` (None: not known yet) when it holds label
    files made for another grid, or for one no ``map.json`` states."""
    labels = _present(out, LABEL_FILES)
    if not labels:
        return
    previous = _previous_grid(out)
    if previous is None:
        why: str | None = "no readable map.json states their grid"
    else:
        why = None if georef is None else georefs_agree(georef, previous)
    if why is not None:
        raise InputError(
            f"--out {out}: {', '.join(labels)} belong to the map there and would not fit the "
            f"new one ({why}); mafs tiles deletes only what it writes: move them away, or "
            "rebuild on the same grid"
        )


@contextlib.contextmanager
def staged_map_dir(out: Path, option: str = "--out") -> Iterator[Path]:
    """A staging folder whose files move into ``out`` (``map.json`` last) when the block
    succeeds; a write the disk cannot take is an :class:`OutputError` naming ``out`` (as
    the command-line ``option`` that gave it)."""
    staging = make_staging_folder(out)
    try:
        yield staging
        out.mkdir(exist_ok=True)
        names = sorted(p.name for p in staging.iterdir())
        for name in sorted(names, key=lambda n: n == MAP_JSON):  # map.json last
            os.replace(staging / name, out / name)
    except Exception as exc:
        reason = disk_full_reason(exc)
        if reason is None:
            raise
        raise OutputError(f"{option} {out}", reason) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def map_output(
    out: Path, *, force: bool, inputs: Sequence[Path] = (), grid: MapGeoref | None = None
) -> Iterator[Path]:
    """Write a map into ``out``: checked (:func:`check_out_dir`; ``grid``, where known
    beforehand, against the label files there), locked, staged. Yields the staging folder;
    the label files are checked against the staged ``map.json`` before anything moves."""
    with output_lock(out):
        check_out_dir(out, force, inputs)
        if grid is not None:
            check_labels_fit(out, grid)
        remove_abandoned_staging(out, MAP_FILES)
        with staged_map_dir(out) as staging:
            yield staging
            check_labels_fit(out, read_map_json(MapLayout(staging).map_json).georef)


@dataclass(frozen=True)
class TileJob:
    """Everything ``mafs tiles`` needs to stitch one map from tiles."""

    bounds: Bounds
    zoom: int
    source: str
    out: Path
    cache: Path | None = None
    download: DownloadConfig = field(default_factory=DownloadConfig)
    allow_missing: bool = False
    fill: tuple[int, int, int] = (0, 0, 0)
    cog: bool = False
    force: bool = False
    attribution: tuple[str, ...] = ()
    progress: bool = True
    workers: int = 4
    max_tiles: int = DEFAULT_MAX_TILES
    inputs: tuple[Path, ...] = ()
    """Files the area was read from (a route's telemetry and camera): ``out`` never
    touches them."""
    tile_size: int | None = None
    """Pixels of a tile; None: read from the first tile (256, 512 or 1024)."""
    subdomains: tuple[str, ...] = ("a", "b", "c")


def default_cache_dir(template: str) -> Path:
    import hashlib

    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    digest = hashlib.sha256(template.encode("utf-8")).hexdigest()[:16]
    return base / "mafs" / "tiles" / digest


def build_from_tiles(job: TileJob) -> MapInfo:
    """Fetch (if remote), check and stitch the tiles of ``job`` into ``job.out``."""
    from mafs_tools.tiles.sources import open_source

    if not 0 <= job.zoom <= MAX_ZOOM:
        raise InputError(f"--zoom {job.zoom}: must be in 0..{MAX_ZOOM}")
    check_coverage_box(job.bounds)
    source = open_source(job.source, job.subdomains, "" if job.tile_size == 256 else "@2x")
    tiles = MosaicPlan.for_box(job.bounds, job.zoom).check_size(job.max_tiles).tiles
    known = MosaicPlan.for_box(job.bounds, job.zoom, job.tile_size) if job.tile_size else None
    local = () if isinstance(source, UrlTemplate) else (Path(job.source),)
    inputs = (*job.inputs, *local)
    grid = known.georef if known else None
    with map_output(job.out, force=job.force, inputs=inputs, grid=grid) as staging:
        staged = MapLayout(staging)
        sizes = (job.tile_size,) if job.tile_size else TILE_SIZES
        reader = _tile_reader(job, source, tiles, sizes)
        size = job.tile_size or detect_tile_size(reader, tiles, sizes) or TILE_SIZES[0]
        plan = known or MosaicPlan.for_box(job.bounds, job.zoom, size)
        result = stitch_to_geotiff(
            plan, reader, staged.image_tif, fill=job.fill, cog=job.cog,
            workers=job.workers, progress=job.progress,
        )  # fmt: skip
        _check_stitched(job, result, len(plan.tiles))
        extra: dict[str, Any] = {"image_source": f"XYZ tiles: {public_source_name(job.source)}"}
        extra.update(tile_zoom=job.zoom, tile_size=size)
        if result.missing:
            extra["missing_tiles"] = sorted(tile_name(t) for t in result.missing)
            extra["missing_tile_fill"] = list(job.fill)
        info = MapInfo(plan.georef, attribution=job.attribution, extra=extra)
        geotiff_to_png(staged.image_tif, staged.image_png)
        write_map_dir(staging, info)
    return info


def _tile_reader(
    job: TileJob, source: Any, tiles: Sequence[Tile], sizes: tuple[int, ...]
) -> Callable[[Tile], Any]:
    """What reads a tile's bytes: the source itself, or (for a URL) the cache after
    downloading the missing tiles (images of one of ``sizes`` pixels); too many failed
    downloads are an InputError."""
    if not isinstance(source, UrlTemplate):
        return source.read
    cache = TileCache(job.cache or default_cache_dir(source.cache_key))
    report = TileDownloader(source, cache, job.download, sizes).download(tiles, job.progress)
    if len(report.missing) == len(tiles):
        raise InputError(
            f"--source {public_source_name(job.source)}: no tile could be fetched: "
            f"{list_tiles(report.missing)}"
        )
    if report.missing and not job.allow_missing:
        raise InputError(
            f"--source {public_source_name(job.source)}: {len(report.missing)} of "
            f"{len(tiles)} tiles missing: {list_tiles(report.missing)}; rerun to fetch "
            "them (the cache keeps the rest), or pass --allow-missing"
        )
    return cache.read


def _check_stitched(job: TileJob, result: StitchResult, count: int) -> None:
    """Refuse a mosaic with no tile, or with missing tiles unless ``allow_missing``."""
    if len(result.missing) == count:
        raise InputError(
            f"--source {public_source_name(job.source)}: none of the {count} tiles "
            f"of the box at zoom {job.zoom} is there: {list_tiles(result.missing)}"
        )
    if result.missing and not job.allow_missing:
        raise InputError(
            f"--source {public_source_name(job.source)}: {len(result.missing)} tiles "
            f"missing: {list_tiles(result.missing)}; pass --allow-missing to fill them"
        )


# ----------------------------------------------------------------------------- imports


def to_rgb8(raster: Raster) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 of any raster: uint8 bands are kept (1 band -> grey, first three of
    more); other dtypes are stretched linearly between the 0.5 and 99.5 percentiles of the
    valid pixels of each band (a band of one value is mid grey). Nodata pixels (and NaN or
    infinite ones) are 0. The raster must hold a valid pixel."""
    pixels = raster.pixels
    bands = pixels[..., None] if pixels.ndim == 2 else pixels
    if bands.shape[2] >= 3:
        bands = bands[..., :3]
    valid = ~raster.nodata if raster.nodata is not None else np.ones(bands.shape[:2], bool)
    if bands.dtype.kind == "f":
        valid = valid & np.isfinite(bands).all(axis=2)
    if bands.dtype != np.uint8:
        out = np.zeros(bands.shape, dtype=np.uint8)
        for b in range(bands.shape[2]):
            out[..., b] = _stretch_band(bands[..., b], valid)
        bands = out
    if bands.shape[2] == 1:
        bands = np.repeat(bands, 3, axis=2)
    if valid.all():
        return np.ascontiguousarray(bands)
    return np.where(valid[..., None], bands, 0).astype(np.uint8)


def _stretch_band(values: NDArray[np.generic], valid: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """(H, W) uint8 of one band, stretched over its valid pixels' 0.5..99.5 percentiles."""
    band = np.where(valid, values, 0).astype(np.float64)
    low, high = (float(v) for v in np.percentile(band[valid], [0.5, 99.5]))
    if not math.isfinite(high - low):  # values near the float64 limits: halve them first
        band, low, high = band / 2, low / 2, high / 2
    if not high > low:
        return np.where(valid, FLAT_BAND_VALUE, 0).astype(np.uint8)
    stretched = (np.clip(band, low, high) - low) * (255.0 / (high - low))
    return np.where(valid, stretched, 0).round().astype(np.uint8)


def import_map(
    out: Path, make: Callable[[], Raster], *, source_name: str, force: bool = False,
    inputs: Sequence[Path] = (), cog: bool = False, attribution: tuple[str, ...] = (),
) -> MapInfo:  # fmt: skip
    """Write ``img.tif``, ``img.png``, ``map.json`` and ``detail.txt`` of the raster that
    ``make`` reads or places (called once ``out`` has passed its checks)."""
    with map_output(out, force=force, inputs=inputs) as staging:
        raster = make()
        rgb = to_rgb8(raster)
        info = MapInfo(raster.georef, attribution=attribution, extra={"image_source": source_name})
        staged = MapLayout(staging)
        write_geotiff(staged.image_tif, rgb, raster.georef, cog=cog)
        geotiff_to_png(staged.image_tif, staged.image_png)
        write_map_dir(staging, info)
    return info


def complete_map_dir(map_dir: Path, force: bool = False) -> MapInfo:
    """Write ``map.json``, ``detail.txt`` and ``img.png`` of a folder holding only a
    georeferenced ``img.tif`` (EPSG:3857), from the GeoTIFF's own georeference. The
    ``img.tif`` (the input) is never written; an ``img.png`` or ``detail.txt`` already
    there is kept unless ``force``."""
    layout = MapLayout(map_dir)
    tif = layout.image_tif
    if not tif.is_file():
        raise MissingFileError(tif, "georeferenced img.tif")
    with output_lock(map_dir):
        if layout.map_json.exists() and not force:
            raise InputError(
                f"{layout.map_json}: exists; the map is complete (pass --force to rewrite)"
            )
        georef = read_geotiff_georef(tif)
        check_map_geotiff(tif)
        info = MapInfo(
            georef, extra={"image_source": "img.tif (georeference read from the GeoTIFF)"}
        )
        remove_abandoned_staging(map_dir, MAP_FILES)
        with staged_map_dir(map_dir, "--complete") as staging:
            staged = MapLayout(staging)
            if force or not os.path.lexists(layout.image_png):
                geotiff_to_png(tif, staged.image_png)
            write_map_dir(staging, info)
            if not force and os.path.lexists(layout.detail_txt):
                staged.detail_txt.unlink()  # keep the one there
    return info
