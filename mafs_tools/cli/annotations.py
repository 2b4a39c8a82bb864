"""``mafs annotations``: labelled images -> a training dataset."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from mafs_tools.cli.options import echo_json, json_option, out_option


@click.group(name="annotations")
def annotations_group() -> None:
    """Annotation tools (EISeg): convert annotations into a training set, or write them
    from a simulated route.

    \b
    Example:
      mafs annotations convert flight/frames --out dataset
    """


@annotations_group.command()
@click.argument("image_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@out_option("Dataset folder to write.")
@click.option(
    "--labels",
    "label_list",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="EISeg label list (default: IMAGE_DIR/label/labels.txt).",
)
@click.option(
    "--map",
    "mapping",
    multiple=True,
    metavar="NAME=ID",
    help="Map an EISeg label name to a mafs class id (repeatable).",
)
@click.option(
    "--unlabelled",
    type=click.Choice(["ignore", "ground"]),
    default="ignore",
    show_default=True,
    help="What EISeg's unlabelled pixels (id 0) become: ignored in training, or ground.",
)
@json_option
def convert(
    image_dir: Path,
    out: Path,
    label_list: Path | None,
    mapping: tuple[str, ...],
    unlabelled: str,
    as_json: bool,
) -> None:
    """Convert EISeg annotations of IMAGE_DIR (grayscale, pseudo-colour, COCO or 0.5 JSON)
    into OUT/images, OUT/masks (mafs class ids), splits.json and stats.json.

    \b
    Example:
      mafs annotations convert flight/frames --out dataset
      mafs annotations convert frames --labels my_labels.txt --map wall=1 --out dataset
    """
    from annotations.dataset import convert_folder
    from annotations.eiseg import read_label_list
    from mafs_tools.dataset.guard import check_output_apart, output_lock

    check_output_apart(out, [image_dir, label_list])
    overrides = _overrides(mapping)
    labels = read_label_list(label_list) if label_list else None
    with output_lock(out):
        stats = convert_folder(image_dir, out, labels, overrides, unlabelled)
    for problem in stats.problems:
        click.echo(f"mafs: warning: {problem}", err=True)
    if as_json:
        echo_json(dataclasses.asdict(stats))
        return
    sources = ", ".join(f"{count} {name}" for name, count in stats.sources.items())
    total = sum(stats.pixels.values()) + stats.ignored_pixels
    shares = ", ".join(f"{name} {count / total:.1%}" for name, count in stats.pixels.items())
    click.echo(f"wrote {out}: {stats.images} images ({sources})")
    click.echo(f"  classes: {shares}; ignored {stats.ignored_pixels / max(total, 1):.1%}")
    if stats.problems:
        click.echo(f"  skipped {len(stats.problems)} images (see the warnings above)")


def _overrides(mapping: tuple[str, ...]) -> dict[str, int]:
    """``--map NAME=ID`` entries: a label name (not empty, once) and a class id 0..6."""
    overrides: dict[str, int] = {}
    for item in mapping:
        name, sep, value = item.partition("=")
        name, value = name.strip().lower(), value.strip()
        if not sep or not name or not value.isdecimal() or int(value) > 6:
            raise click.BadParameter(
                f"expected NAME=ID with a label name and ID in 0..6, got {item!r}",
                param_hint="--map",
            )
        if overrides.get(name, int(value)) != int(value):
            raise click.BadParameter(
                f"{name} is mapped twice ({overrides[name]} and {value})", param_hint="--map"
            )
        overrides[name] = int(value)
    return overrides


@annotations_group.command("from-route")
@click.argument("route_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@out_option("Image folder to write: the frames, and EISeg's files in OUT/label/.")
@click.option(
    "--every",
    type=click.IntRange(1),
    default=1,
    show_default=True,
    help="Annotate every Nth frame.",
)
@click.option("--max-frames", type=click.IntRange(1), help="Annotate at most this many frames.")
@json_option
def from_route(
    route_dir: Path, out: Path, every: int, max_frames: int | None, as_json: bool
) -> None:
    """Write EISeg annotations of a simulated route's frames, as EISeg writes them.

    The simulator's true views (ROUTE_DIR/route/labels_true/) stand in for an annotator:
    for every Nth frame, OUT gets the frame and OUT/label/ the grayscale <stem>.png,
    <stem>_pseudo.png, labels.txt and the COCO annotations.json, with an annotator's own
    label ids (mafs annotations convert maps them by name).

    \b
    Example:
      mafs annotations from-route sim/200m --every 4 --out sim/annotated
      mafs annotations convert sim/annotated --out sim/dataset
    """
    from annotations.from_route import write_eiseg_annotations

    if out.resolve().is_relative_to(route_dir.resolve()):
        raise click.BadParameter(f"{out} is inside the route {route_dir}", param_hint="--out")
    summary = write_eiseg_annotations(route_dir, out, every, max_frames)
    if as_json:
        echo_json({"out": str(out), "frames": len(summary.frames), "polygons": summary.polygons})
    else:
        click.echo(
            f"wrote {out}: {len(summary.frames)} frames with EISeg annotations "
            f"({summary.polygons} polygons) in {out / 'label'}"
        )
