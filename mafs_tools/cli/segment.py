"""``mafs segment``: label images, a route's frames or a whole map with an exported model."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import device_option, resolve_device


@click.command()
@click.argument("model", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("target", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Where label PNGs go (default: a route's route/labels/, a map's label.png).",
)
@click.option(
    "--tile-overlap",
    type=click.IntRange(0),
    default=64,
    show_default=True,
    help="Overlap of the map tiles, px (blended).",
)
@click.option(
    "--batch",
    type=click.IntRange(1),
    default=4,
    show_default=True,
    help="Images or tiles per model call.",
)
@device_option
@click.option(
    "--force",
    is_flag=True,
    help="Replace existing masks: a map's label.png / label.tif, a route's route/labels/.",
)
def segment(
    model: Path,
    target: Path,
    out: Path | None,
    tile_overlap: int,
    batch: int,
    device: str,
    force: bool,
) -> None:
    """Segment TARGET: an image, a folder of images, a route directory or a map directory.

    A map gets label.png and label.tif (a GeoTIFF with the map's georeference); a route
    gets route/labels/<stem>.png per frame (its manifest.json is updated); images get
    labels/<stem>.png beside them. Existing masks are replaced only with --force. Beside
    the frames' masks goes confusion.json, the model card's validation (confusion matrix,
    per-class IoU), which mafs localize --masks weighs SWA's classes by.

    Frames are segmented whole (resized to the model's input); a map is segmented in
    overlapping tiles at its own resolution and blended. The model is checked against
    its card (input channels and size, output classes) before any image is read.

    \b
    Example:
      mafs segment runs/segformer/best.onnx helsinki/200m --force  # -> route/labels/
      mafs segment runs/unet/best.onnx helsinki/map --force        # -> map label.png
    """
    from mafs_tools.dataset import MapDir
    from mafs_tools.dataset.guard import check_output_apart
    from mafs_tools.inference import Segmenter
    from mafs_tools.modelcard import card_path
    from mafs_tools.segment import (
        check_plan,
        is_map_dir,
        plan_frames,
        plan_map,
        segment_frames,
        segment_map,
    )

    if out is not None:
        check_output_apart(out, [model, card_path(model), target])
    map_dir = MapDir.open(target) if is_map_dir(target) else None
    plan = plan_map(map_dir, out) if map_dir is not None else plan_frames(target, out)
    check_plan(plan, [model, card_path(model)], force)
    segmenter = Segmenter(model, device=resolve_device(device))
    segmenter.probe()
    if map_dir is not None:
        width, height = segment_map(segmenter, map_dir, plan, tile_overlap, batch)
        png, tif = (job.destination for job in plan.jobs)
        click.echo(f"wrote {png} and {tif.name} ({width}x{height} px)")
        return
    count = segment_frames(segmenter, plan, batch)
    click.echo(f"wrote {count} label PNGs to {plan.folder}")
