"""``mafs osm``: a semantic map from OpenStreetMap."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from mafs_tools.cli.limits import max_memory_option
from mafs_tools.cli.options import (
    bbox_option,
    echo_json,
    json_option,
    verbosity_options,
)

if TYPE_CHECKING:
    from mafs_tools.geo import Bounds


@click.command()
@click.argument("osm_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--map",
    "map_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Map directory: its map.json grid is used; without one, a new grid is made.",
)
@bbox_option("WEST,SOUTH,EAST,NORTH of a new map (default: the extract's bounding box).")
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
@max_memory_option
@json_option
@verbosity_options
def osm(
    osm_file: Path,
    map_dir: Path,
    bbox: Bounds | None,
    zoom: int,
    image: bool,
    force: bool,
    max_memory: int | None,
    as_json: bool,
    verbose: int,
    quiet: bool,
) -> None:
    """Rasterise an OpenStreetMap extract into MAP_DIR/label.png (mafs-sat class ids).

    Buildings -> 1, roads -> 2, vegetation -> 3, water -> 6, everything else 0. Writes
    label.png, label_preview.png (with a legend of the classes) and map.json (with the
    ODbL attribution); --image also a rendered RGB img.png.

    \b
    Example:
      mafs osm data/osm/Helsinki.osm.pbf --map helsinki/map --zoom 18 --image
    """
    import logging

    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.dataset.layout import MapLayout
    from mafs_tools.osm import build_map_dir, class_shares

    check_output_apart(map_dir, [osm_file], option="--map")
    with output_lock(map_dir):
        info, labels = build_map_dir(
            osm_file,
            map_dir,
            zoom=zoom,
            bbox=bbox,
            image=image,
            force=force,
            log=logging.getLogger("mafs_tools.cli").info,
            max_memory=max_memory,
        )
    shares = class_shares(labels)
    summary = ", ".join(f"{name} {share:.1%}" for name, share in shares.items())
    label_png = MapLayout.at(map_dir).label_png
    if as_json:
        georef = info.georef
        echo_json(
            {
                "label": str(label_png),
                "width": georef.width,
                "height": georef.height,
                "meters_per_pixel": round(georef.meters_per_pixel, 4),
                "class_shares": {name: round(share, 4) for name, share in shares.items()},
            }
        )
        return
    click.echo(f"wrote {label_png} ({info.georef.meters_per_pixel:.3f} m/px): {summary}")
