"""``mafs osm``: a semantic map from OpenStreetMap."""

from __future__ import annotations

from pathlib import Path

import click


def _parse_bbox(ctx: click.Context, param: click.Parameter, value: str | None) -> object:
    if value is None:
        return None
    from mafs_tools.errors import GeoreferenceError
    from mafs_tools.geo import Bounds

    try:
        west, south, east, north = (float(v) for v in value.split(","))
        return Bounds(west, south, east, north)
    except (ValueError, GeoreferenceError) as exc:
        raise click.BadParameter(f"expected WEST,SOUTH,EAST,NORTH in degrees ({exc})") from None


@click.command()
@click.argument("osm_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--map",
    "map_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Map directory: its map.json grid is used; without one, a new grid is made.",
)
@click.option(
    "--bbox",
    callback=_parse_bbox,
    help="WEST,SOUTH,EAST,NORTH of a new map (default: the extract's bounding box).",
)
@click.option(
    "--zoom",
    type=click.IntRange(10, 23),
    default=19,
    show_default=True,
    help="XYZ zoom level whose pixel size a new map gets.",
)
@click.option(
    "--image",
    is_flag=True,
    help="Also write img.png: a textured stand-in for satellite imagery (for RGB baselines).",
)
@click.option("--force", is_flag=True, help="Replace an existing label.png.")
def osm(osm_file: Path, map_dir: Path, bbox: object, zoom: int, image: bool, force: bool) -> None:
    """Rasterise an OpenStreetMap extract into MAP_DIR/label.png (mafs-sat class ids).

    Buildings -> 1, roads -> 2, vegetation -> 3, water -> 6, everything else 0. Writes
    label.png, label_preview.png and map.json (with the ODbL attribution).
    """
    from dataclasses import replace

    from mafs_tools.classes import colourise
    from mafs_tools.dataset import MapInfo, read_map_json, write_map_dir
    from mafs_tools.dataset.atomic import atomic_write_image
    from mafs_tools.errors import InputError
    from mafs_tools.geo import MapGeoref
    from mafs_tools.osm import OSM_ATTRIBUTION, class_shares, header_bounds, rasterize, read_osm

    label_path = map_dir / "label.png"
    if label_path.exists() and not force:
        raise InputError(f"{label_path}: already exists; pass --force to replace it")
    features = read_osm(osm_file)
    if (map_dir / "map.json").is_file():
        if bbox is not None:
            raise click.BadParameter("the map already has a grid (map.json)", param_hint="--bbox")
        info = read_map_json(map_dir / "map.json")
        if OSM_ATTRIBUTION not in info.attribution:
            info = replace(info, attribution=(*info.attribution, OSM_ATTRIBUTION))
    else:
        bounds = bbox or header_bounds(osm_file) or features.extent
        info = MapInfo(
            MapGeoref.from_bounds_at_zoom(bounds, zoom),
            attribution=(OSM_ATTRIBUTION,),
            extra={"label_source": f"openstreetmap:{osm_file.name}"},
        )
    georef = info.georef
    click.echo(f"rasterising {osm_file.name} onto {georef.width}x{georef.height} px", err=True)
    labels = rasterize(features, georef)
    rgb = None
    if image:
        from mafs_tools.simulate.render import render_map_image

        rgb = render_map_image(labels, georef.meters_per_pixel)
        info = replace(
            info, extra={**info.extra, "image_source": "rendered from OpenStreetMap by mafs"}
        )
    write_map_dir(map_dir, info, image=rgb, labels=labels)
    small = max(1, max(georef.width, georef.height) // 2048)
    atomic_write_image(map_dir / "label_preview.png", colourise(labels[::small, ::small]))
    shares = class_shares(labels)
    summary = ", ".join(f"{name} {share:.1%}" for name, share in shares.items())
    click.echo(f"wrote {label_path} ({georef.meters_per_pixel:.3f} m/px): {summary}")
