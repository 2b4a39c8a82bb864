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
@click.option("--force", is_flag=True, help="Replace an existing map label.png.")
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

    A map gets label.png and label.tif (a GeoTIFF with the map's georeference).

    Frames are segmented whole (resized to the model's input); a map is segmented in
    overlapping tiles at its own resolution and blended.

    \b
    Example:
      mafs segment runs/segformer/best.onnx helsinki/200m     # -> route/labels/
      mafs segment runs/unet/best.onnx helsinki/map --force   # -> map label.png
    """
    from tqdm import tqdm

    from mafs_tools.classes import SAT_SCHEMA, uav_to_sat_lut
    from mafs_tools.dataset import MapDir, RouteDir
    from mafs_tools.dataset.guard import check_output_apart
    from mafs_tools.dataset.labels import decode_image, write_label_png
    from mafs_tools.dataset.layout import LABELS_DIR, label_path_for
    from mafs_tools.dataset.route import is_route_dir
    from mafs_tools.errors import InputError
    from mafs_tools.inference import Segmenter
    from mafs_tools.tiles.geotiff import write_geotiff

    if out is not None:
        check_output_apart(out, [model, target])
    segmenter = Segmenter(model, device=resolve_device(device))
    if (target / "map.json").is_file() or (target / "detail.txt").is_file():
        map_dir = MapDir.open(target)
        destination = (out / "label.png") if out else map_dir.path / "label.png"
        if destination.exists() and not force:
            raise InputError(f"{destination}: exists; pass --force to replace it")
        labels = segmenter.segment_tiled(
            map_dir.read_image(), overlap=tile_overlap, batch=batch, progress=True
        )
        if map_dir.info.label_schema == SAT_SCHEMA:
            labels = uav_to_sat_lut()[labels]  # roof -> building, vehicle -> road
        write_label_png(destination, labels)
        geotiff = write_geotiff(destination.with_name("label.tif"), labels, map_dir.georef)
        click.echo(
            f"wrote {destination} and {geotiff.name} ({labels.shape[1]}x{labels.shape[0]} px)"
        )
        return
    if is_route_dir(target):
        route = RouteDir.open(target)
        folder = out or route.layout.labels_dir
        jobs = [
            (route.frame_path(i), label_path_for(folder, route.frames.frame[i]))
            for i in range(len(route.frames))
        ]
    else:
        images = (
            [target]
            if target.is_file()
            else sorted(
                p for p in target.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif")
            )
        )
        if not images:
            raise InputError(f"{target}: no images to segment")
        folder = out or (target.parent if target.is_file() else target) / LABELS_DIR
        jobs = [(p, label_path_for(folder, p.name)) for p in images]
    for start in tqdm(range(0, len(jobs), batch), desc="segment", unit="batch"):
        chunk = jobs[start : start + batch]
        frames = []
        for source, _ in chunk:
            image = decode_image(source)
            frames.append(image[..., :3] if image.ndim == 3 else image[..., None].repeat(3, 2))
        for (_, destination), mask in zip(chunk, segmenter.segment(frames), strict=True):
            write_label_png(destination, mask)
    click.echo(f"wrote {len(jobs)} label PNGs to {folder}")
