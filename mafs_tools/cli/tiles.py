"""``mafs tiles``: a georeferenced map from XYZ tiles, an orthophoto or a corner-placed image."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from mafs_tools.cli.options import bbox_option, comma_floats, options_object

if TYPE_CHECKING:
    from mafs_tools.dataset import MapInfo
    from mafs_tools.geo import Bounds
    from mafs_tools.tiles.build import TileJob

_NUMBER = r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_SIZE = re.compile(rf"^\s*{_NUMBER}\s*(m|km)?\s*(?:x\s*{_NUMBER}\s*(m|km)?)?\s*$", re.IGNORECASE)


def _size_m(ctx: click.Context, param: click.Parameter, text: str) -> tuple[float, float]:
    """``--size 2000m``, ``2km`` or ``2000mx1500m`` -> (width, height) in metres."""
    match = _SIZE.match(text)
    if not match:
        raise click.BadParameter(f"{text!r}: expected e.g. 2000m, 2km or 2000mx1500m")
    scale = {"km": 1000.0}
    width = float(match.group(1)) * scale.get((match.group(2) or "m").lower(), 1.0)
    height = width
    if match.group(3):
        height = float(match.group(3)) * scale.get((match.group(4) or "m").lower(), 1.0)
    if not (0 < width <= 100_000 and 0 < height <= 100_000):
        raise click.BadParameter(f"{text!r}: must be positive and at most 100 km")
    return width, height


def _seconds(low: float, high: float, *, low_open: bool) -> Callable[..., float]:
    """A click callback for a duration in seconds within ``low``..``high`` (finite)."""

    def check(ctx: click.Context, param: click.Parameter, value: float) -> float:
        above = value > low if low_open else value >= low
        if not (math.isfinite(value) and above and value <= high):
            bound = f"> {low:g}" if low_open else f">= {low:g}"
            raise click.BadParameter(f"{value}: must be {bound} and at most {high:g} seconds")
        return value

    return check


def _subdomains(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, ...]:
    from mafs_tools.tiles.sources import parse_subdomains

    try:
        return parse_subdomains(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def _user_agent(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    from mafs_tools.errors import ConfigError
    from mafs_tools.tiles.download import check_user_agent

    if value is None:
        return None
    try:
        return check_user_agent(value)
    except ConfigError as exc:
        raise click.BadParameter(str(exc)) from None


def _centre(lat: float, lon: float) -> tuple[float, float]:
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ValueError("outside the globe")
    return lat, lon


def _rgb(r: float, g: float, b: float) -> tuple[int, int, int]:
    if not all(0 <= v <= 255 for v in (r, g, b)):
        raise ValueError("values must be in 0..255")
    return int(r), int(g), int(b)


@click.command()
@click.option(
    "--route",
    "route_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Cover this route's track plus a margin (the camera footprint at its highest altitude).",
)
@bbox_option("Cover WEST,SOUTH,EAST,NORTH (degrees).")
@click.option(
    "--center",
    callback=comma_floats(("LAT", "LON"), _centre, "degrees"),
    help="Cover a box centred on LAT,LON (with --size).",
)
@click.option(
    "--size",
    "size",
    default="2000m",
    show_default=True,
    callback=_size_m,
    help="Box size for --center (2000m, 2km, 2000mx1500m).",
)
@click.option(
    "--margin", type=float, help="Margin around a --route's track, metres (default: footprint)."
)
@click.option("--zoom", type=int, default=19, show_default=True, help="XYZ zoom level, 0..22.")
@click.option(
    "--source",
    help="URL template (https://host/{z}/{x}/{y}.png; {s} {q} {-y} {r}), a Z/X/Y tile folder, "
    "or an .mbtiles file. You are responsible for the terms of the service you use.",
)
@click.option(
    "--tile-size",
    type=click.Choice(["auto", "256", "512", "1024"]),
    default="auto",
    show_default=True,
    help="Pixels of a tile (auto: read from the first tile); the map keeps the tiles' own "
    "resolution. With 256, {r} in a URL is empty, else @2x.",
)
@click.option(
    "--subdomains",
    default="abc",
    show_default=True,
    callback=_subdomains,
    help="Values of {s} in a URL template: letters (abc) or a comma list (t0,t1,t2).",
)
@click.option(
    "--from-geotiff",
    "from_geotiff",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Import an orthophoto in any CRS, reprojected to EPSG:3857.",
)
@click.option(
    "--from-corners",
    "from_corners",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Import an image placed by --corners.",
)
@click.option(
    "--corners",
    help="TL_LAT,TL_LON,BR_LAT,BR_LON (north-up) or four lat,lon pairs TL,TR,BR,BL.",
)
@click.option(
    "--complete",
    "complete",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Complete a map directory holding only a georeferenced img.tif (writes map.json, ...).",
)
@click.option(
    "--resolution",
    type=float,
    help="Imports: ground metres per pixel of the result (default: the source's own).",
)
@click.option("--out", type=click.Path(path_type=Path), help="Map directory to write.")
@click.option("--cache", type=click.Path(file_okay=False, path_type=Path), help="Tile cache.")
@click.option(
    "--concurrency",
    type=click.IntRange(1, 64),
    default=8,
    show_default=True,
    help="Tile downloads at once.",
)
@click.option(
    "--user-agent",
    callback=_user_agent,
    help="User-Agent header of tile requests (printable ASCII).",
)
@click.option(
    "--retries",
    type=click.IntRange(1, 100),
    default=5,
    show_default=True,
    help="Attempts per tile.",
)
@click.option(
    "--backoff",
    type=float,
    default=0.5,
    show_default=True,
    callback=_seconds(0, 3600, low_open=False),
    help="First back-off, s.",
)
@click.option(
    "--retry-after-max",
    type=float,
    default=60.0,
    show_default=True,
    callback=_seconds(0, 3600, low_open=False),
    help="Cap on Retry-After, s.",
)
@click.option(
    "--timeout",
    type=float,
    default=20.0,
    show_default=True,
    callback=_seconds(0, 3600, low_open=True),
    help="Total time limit of one tile request (connecting, redirects, whole body), s.",
)
@click.option(
    "--max-tiles",
    type=click.IntRange(min=1),
    default=16_384,
    show_default=True,
    help="Refuse a map needing more tiles than this (16,384 tiles of 256 px: 3.2 GB of RGB).",
)
@click.option(
    "--allow-missing",
    is_flag=True,
    help="Fill tiles that cannot be had (--fill) and list them in map.json.",
)
@click.option(
    "--fill",
    default="0,0,0",
    show_default=True,
    callback=comma_floats(("R", "G", "B"), _rgb, "0..255"),
    help="R,G,B of missing tiles.",
)
@click.option("--cog", is_flag=True, help="Write img.tif as a Cloud-Optimised GeoTIFF.")
@click.option("--attribution", multiple=True, help="Attribution line for map.json (repeatable).")
@click.option(
    "--force",
    is_flag=True,
    help="Replace the map files in --out (label files are kept where the grid stays the same).",
)
@click.option("--quiet", is_flag=True, help="No progress bars.")
def tiles(**params: Any) -> None:
    """Write a map directory (img.png, img.tif in EPSG:3857, map.json, detail.txt).

    From tiles: one of --route ROUTE_DIR, --bbox W,S,E,N or --center LAT,LON --size 2000m,
    with --source and --zoom. Or import --from-geotiff ORTHO.tif, or --from-corners IMAGE
    --corners ..., or --complete a MAP_DIR holding only img.tif.

    \b
    Example:
      mafs tiles --bbox 24.93,60.16,24.95,60.17 --source tiles/ --zoom 18 --out helsinki/map
      mafs tiles --from-geotiff ortho.tif --out site/map
    """
    run_tiles(options_object(TilesArgs, params))


@dataclass(frozen=True)
class TilesArgs:
    """Every option of ``mafs tiles``, as click parsed them."""

    route_dir: Path | None
    bbox: Bounds | None
    center: tuple[float, float] | None
    size: tuple[float, float]
    margin: float | None
    zoom: int
    source: str | None
    tile_size: str
    subdomains: tuple[str, ...]
    from_geotiff: Path | None
    from_corners: Path | None
    corners: str | None
    complete: Path | None
    resolution: float | None
    out: Path | None
    cache: Path | None
    concurrency: int
    user_agent: str | None
    retries: int
    backoff: float
    retry_after_max: float
    timeout: float
    max_tiles: int
    allow_missing: bool
    fill: tuple[int, int, int]
    cog: bool
    attribution: tuple[str, ...]
    force: bool
    quiet: bool


def run_tiles(args: TilesArgs) -> None:
    """Dispatch to completing, importing or stitching a map (see :func:`tiles`)."""
    from mafs_tools.errors import InputError

    _check_one_mode(args)
    if args.resolution is not None and not args.resolution > 0:
        raise InputError(f"--resolution {args.resolution}: must be positive metres per pixel")
    if args.complete is not None:
        from mafs_tools.tiles.build import complete_map_dir

        info = complete_map_dir(args.complete, force=args.force)
        click.echo(f"completed {args.complete}: {_summary(info)}")
        return
    if args.out is None:
        raise InputError("--out MAP_DIR is required")
    if args.from_geotiff is not None or args.from_corners is not None:
        _import(args, args.out)
        return
    from mafs_tools.tiles.build import build_from_tiles

    info = build_from_tiles(_tile_job(args, args.out))
    missing = info.extra.get("missing_tiles", [])
    note = f", {len(missing)} missing tiles filled" if missing else ""
    click.echo(f"wrote {args.out}: {_summary(info)}{note}")


def _check_one_mode(args: TilesArgs) -> None:
    from mafs_tools.errors import InputError

    modes = [
        name
        for name, given in (
            ("--route/--bbox/--center", bool(args.route_dir or args.bbox or args.center)),
            ("--from-geotiff", args.from_geotiff is not None),
            ("--from-corners", args.from_corners is not None),
            ("--complete", args.complete is not None),
        )
        if given
    ]
    areas = sum(x is not None for x in (args.route_dir, args.bbox, args.center))
    if len(modes) != 1 or areas > 1:
        raise InputError(
            "give exactly one of --route, --bbox, --center, --from-geotiff, --from-corners "
            f"or --complete (got {', '.join(modes) or 'none'})"
        )


def _bounds(args: TilesArgs) -> Bounds:
    """The area to cover: the route's track with a margin, the box, or the centred size."""
    from mafs_tools.errors import InputError
    from mafs_tools.tiles.build import box_around, route_coverage

    if args.route_dir is not None:
        return route_coverage(args.route_dir, args.margin)
    if args.bbox is not None:
        return args.bbox
    if args.center is None:
        raise InputError("give --route, --bbox or --center")
    lat, lon = args.center
    width_m, height_m = args.size
    return box_around(lat, lon, width_m, height_m)


def _tile_job(args: TilesArgs, out: Path) -> TileJob:
    from mafs_tools.errors import InputError
    from mafs_tools.tiles.build import TileJob
    from mafs_tools.tiles.download import DEFAULT_USER_AGENT, DownloadConfig, RetryPolicy

    if args.source is None:
        raise InputError("--source is required: a URL template, a tile folder or an .mbtiles file")
    if not 0 <= args.zoom <= 22:
        raise InputError(f"--zoom {args.zoom}: must be in 0..22")
    bounds = _bounds(args)
    retry = RetryPolicy(
        args.retries, args.backoff, max(args.backoff, 30.0), args.retry_after_max, args.timeout
    )
    download = DownloadConfig(
        concurrency=args.concurrency,
        user_agent=args.user_agent or DEFAULT_USER_AGENT,
        retry=retry,
    )
    return TileJob(
        bounds=bounds,
        zoom=args.zoom,
        source=args.source,
        out=out,
        cache=args.cache,
        download=download,
        allow_missing=args.allow_missing,
        fill=args.fill,
        cog=args.cog,
        force=args.force,
        attribution=args.attribution,
        progress=not args.quiet,
        max_tiles=args.max_tiles,
        inputs=_route_inputs(args.route_dir),
        tile_size=None if args.tile_size == "auto" else int(args.tile_size),
        subdomains=args.subdomains,
    )


def _route_inputs(route_dir: Path | None) -> tuple[Path, ...]:
    """The files of a ``--route`` that ``mafs tiles`` reads (its map may go in the route)."""
    from mafs_tools.dataset.layout import RouteLayout

    if route_dir is None:
        return ()
    layout = RouteLayout.at(route_dir)
    return tuple(
        p for p in (layout.telemetry_csv, layout.gps_txt, layout.camera_json) if p.exists()
    )


def _summary(info: MapInfo) -> str:
    g = info.georef
    return f"{g.width}x{g.height} px, {g.meters_per_pixel:.3f} m/px, {g.crs}"


def _import(args: TilesArgs, out: Path) -> None:
    """``--from-geotiff`` or ``--from-corners``: an image already georeferenced (or placed)."""
    from mafs_tools.errors import InputError
    from mafs_tools.tiles.build import import_map
    from mafs_tools.tiles.geotiff import Corners, Raster, place_by_corners, reproject_to_mercator

    if args.from_geotiff is not None:
        source = args.from_geotiff

        def make() -> Raster:
            return reproject_to_mercator(source, args.resolution)

        name = f"orthophoto {source.name} reprojected to EPSG:3857"
    else:
        if args.from_corners is None or args.corners is None:
            raise InputError("--from-corners needs --corners")
        source = args.from_corners
        placement = Corners.parse(args.corners)

        def make() -> Raster:
            return place_by_corners(_corner_image(source), placement, args.resolution)

        name = f"image {source.name} placed by its corners"
    info = import_map(
        out, make, source_name=name, force=args.force, inputs=[source], cog=args.cog,
        attribution=args.attribution,
    )  # fmt: skip
    click.echo(f"wrote {out}: {_summary(info)}")


def _corner_image(source: Path) -> Any:
    """The 8-bit grey or RGB pixels of an image to place by its corners (alpha dropped)."""
    from mafs_tools.dataset.labels import decode_image
    from mafs_tools.errors import InputError

    image = decode_image(source)
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[..., :3]
    if image.dtype != "uint8":
        raise InputError(f"{source}: an 8-bit image is needed, got {image.dtype}")
    return image
