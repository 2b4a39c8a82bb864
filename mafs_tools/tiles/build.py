"""Build a ``map/`` directory from tiles, an orthophoto, a corner-placed image, or complete
one that holds only a georeferenced ``img.tif``.

Every builder writes into a staging folder beside ``--out`` and moves the files in at the
end (``map.json`` last), so an interrupted or failed run leaves nothing half-written there.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.layout import RouteLayout
from mafs_tools.dataset.mapmeta import MapInfo
from mafs_tools.dataset.route import write_map_dir
from mafs_tools.errors import DatasetError, GeoreferenceError, InputError, MissingFileError
from mafs_tools.geo import MAX_MERCATOR_LAT, Bounds, Tile, offsets_to_lonlat
from mafs_tools.tiles.download import DownloadConfig, TileCache, TileDownloader
from mafs_tools.tiles.geotiff import (
    Raster,
    geotiff_to_png,
    read_geotiff_georef,
    write_geotiff,
)
from mafs_tools.tiles.sources import UrlTemplate, public_url
from mafs_tools.tiles.stitch import (
    DEFAULT_MAX_TILES,
    MosaicPlan,
    detect_tile_size,
    stitch_to_geotiff,
)
from mafs_tools.tiles.tileimage import TILE_SIZES

MAP_FILES = ("img.png", "img.tif", "map.json", "detail.txt")
STALE_FILES = ("label.png", "label.tif", "label_preview.png")
"""Files of an older map that no longer match a rebuilt grid (removed with ``force``)."""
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


def check_out_dir(out: Path, force: bool, sources: Sequence[Path] = ()) -> None:
    """Refuse to overwrite a map (without ``force``) or to write onto an input."""
    for source in sources:
        if out.resolve() == source.resolve().parent and source.name in MAP_FILES:
            raise InputError(f"--out {out}: would overwrite the input {source}")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    existing = [n for n in MAP_FILES if (out / n).exists()]
    if existing and not force:
        raise InputError(
            f"--out {out}: already holds {', '.join(existing)}; pass --force to replace the map"
        )


@contextlib.contextmanager
def staged_map_dir(out: Path) -> Iterator[Path]:
    """A staging folder whose files move into ``out`` when the block succeeds."""
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield staging
        out.mkdir(exist_ok=True)
        for name in STALE_FILES:
            (out / name).unlink(missing_ok=True)
        names = sorted(p.name for p in staging.iterdir())
        for name in sorted(names, key=lambda n: n == "map.json"):  # map.json last
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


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
    check_out_dir(job.out, job.force)
    tiles = MosaicPlan.for_box(job.bounds, job.zoom).check_size(job.max_tiles).tiles
    sizes = (job.tile_size,) if job.tile_size else TILE_SIZES
    if isinstance(source, UrlTemplate):
        cache = TileCache(job.cache or default_cache_dir(source.cache_key))
        downloader = TileDownloader(source, cache, job.download, sizes)
        report = downloader.download(tiles, job.progress)
        if len(report.missing) == len(tiles):
            raise InputError(
                f"--source {public_source_name(job.source)}: no tile could be fetched: "
                f"{list_tiles(report.missing)}"
            )
        reader: Any = cache.read
        if report.missing and not job.allow_missing:
            raise InputError(
                f"--source {public_source_name(job.source)}: {len(report.missing)} of "
                f"{len(tiles)} tiles missing: {list_tiles(report.missing)}; rerun to fetch "
                "them (the cache keeps the rest), or pass --allow-missing"
            )
    else:
        reader = source.read
    size = job.tile_size or detect_tile_size(reader, tiles, sizes) or TILE_SIZES[0]
    plan = MosaicPlan.for_box(job.bounds, job.zoom, size)
    with staged_map_dir(job.out) as staging:
        result = stitch_to_geotiff(
            plan, reader, staging / "img.tif", fill=job.fill, cog=job.cog,
            workers=job.workers, progress=job.progress,
        )  # fmt: skip
        if len(result.missing) == len(tiles):
            raise InputError(
                f"--source {public_source_name(job.source)}: none of the {len(tiles)} tiles "
                f"of the box at zoom {job.zoom} is there: {list_tiles(result.missing)}"
            )
        if result.missing and not job.allow_missing:
            raise InputError(
                f"--source {public_source_name(job.source)}: {len(result.missing)} tiles "
                f"missing: {list_tiles(result.missing)}; pass --allow-missing to fill them"
            )
        extra: dict[str, Any] = {"image_source": f"XYZ tiles: {public_source_name(job.source)}"}
        extra.update(tile_zoom=job.zoom, tile_size=size)
        if result.missing:
            extra["missing_tiles"] = sorted(tile_name(t) for t in result.missing)
            extra["missing_tile_fill"] = list(job.fill)
        info = MapInfo(plan.georef, attribution=job.attribution, extra=extra)
        geotiff_to_png(staging / "img.tif", staging / "img.png")
        write_map_dir(staging, info)
    return info


# ----------------------------------------------------------------------------- imports


def to_rgb8(raster: Raster) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 of any raster: uint8 bands are kept (1 band -> grey, first three of
    more); other dtypes are stretched linearly between the 0.5 and 99.5 percentiles of the
    covered pixels of each band. Uncovered pixels are 0."""
    pixels = raster.pixels
    bands = pixels[..., None] if pixels.ndim == 2 else pixels
    if bands.shape[2] >= 3:
        bands = bands[..., :3]
    if bands.dtype != np.uint8:
        valid = ~raster.nodata if raster.nodata is not None else np.ones(bands.shape[:2], bool)
        out = np.zeros(bands.shape, dtype=np.uint8)
        for b in range(bands.shape[2]):
            values = bands[..., b].astype(np.float64)
            sample = values[valid]
            if sample.size == 0:
                continue
            low, high = np.percentile(sample, [0.5, 99.5])
            scale = 255.0 / (high - low) if high > low else 0.0
            out[..., b] = np.clip((values - low) * scale, 0, 255).round().astype(np.uint8)
        bands = out
    if bands.shape[2] == 1:
        bands = np.repeat(bands, 3, axis=2)
    rgb = np.ascontiguousarray(bands)
    if raster.nodata is not None:
        rgb[raster.nodata] = 0
    return rgb


def write_imported_map(
    raster: Raster, out: Path, *, source_name: str, cog: bool = False,
    attribution: tuple[str, ...] = (),
) -> MapInfo:  # fmt: skip
    """Write ``img.tif``, ``img.png``, ``map.json`` and ``detail.txt`` of an imported raster."""
    rgb = to_rgb8(raster)
    info = MapInfo(raster.georef, attribution=attribution, extra={"image_source": source_name})
    with staged_map_dir(out) as staging:
        write_geotiff(staging / "img.tif", rgb, raster.georef, cog=cog)
        geotiff_to_png(staging / "img.tif", staging / "img.png")
        write_map_dir(staging, info)
    return info


def complete_map_dir(map_dir: Path, force: bool = False) -> MapInfo:
    """Write ``map.json``, ``detail.txt`` and ``img.png`` of a folder holding only a
    georeferenced ``img.tif`` (EPSG:3857), from the GeoTIFF's own georeference."""
    import rasterio

    tif = map_dir / "img.tif"
    if not tif.is_file():
        raise MissingFileError(tif, "georeferenced img.tif")
    if (map_dir / "map.json").exists() and not force:
        raise InputError(
            f"{map_dir / 'map.json'}: exists; the map is complete (pass --force to rewrite)"
        )
    georef = read_geotiff_georef(tif)
    with rasterio.open(tif) as dataset:
        dtypes, count = set(dataset.dtypes), dataset.count
    if dtypes != {"uint8"} or count not in (1, 3, 4):
        raise InputError(
            f"{tif}: a map image must be 8-bit grey, RGB or RGBA (got {count} bands of "
            f"{', '.join(sorted(dtypes))}); import it with --from-geotiff"
        )
    info = MapInfo(georef, extra={"image_source": "img.tif (georeference read from the GeoTIFF)"})
    staging = Path(tempfile.mkdtemp(prefix=".complete-", dir=map_dir))
    try:
        if not (map_dir / "img.png").exists() or force:
            geotiff_to_png(tif, staging / "img.png")
        write_map_dir(staging, info)
        for name in sorted((p.name for p in staging.iterdir()), key=lambda n: n == "map.json"):
            os.replace(staging / name, map_dir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return info
