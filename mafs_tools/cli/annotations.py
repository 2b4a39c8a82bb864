"""``mafs annotations``: labelled images -> a training dataset."""

from __future__ import annotations

from pathlib import Path

import click


@click.group()
def annotations() -> None:
    """Annotation tools (EISeg)."""


@annotations.command()
@click.argument("image_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Dataset folder to write.",
)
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
    "--unlabelled", type=click.Choice(["ignore", "ground"]), default="ignore", show_default=True
)
def convert(
    image_dir: Path, out: Path, label_list: Path | None, mapping: tuple[str, ...], unlabelled: str
) -> None:
    """Convert EISeg annotations of IMAGE_DIR (grayscale, pseudo-colour, COCO or 0.5 JSON)
    into OUT/images, OUT/masks (mafs class ids), splits.json and stats.json."""
    from annotations.dataset import convert_folder
    from annotations.eiseg import read_label_list
    from mafs_tools.dataset.guard import check_output_apart, output_lock

    check_output_apart(out, [image_dir, label_list])
    overrides = {}
    for item in mapping:
        name, sep, value = item.partition("=")
        if not sep or not value.isdigit() or int(value) > 6:
            raise click.BadParameter(
                f"expected NAME=ID with ID in 0..6, got {item!r}", param_hint="--map"
            )
        overrides[name.lower()] = int(value)
    labels = read_label_list(label_list) if label_list else None
    with output_lock(out):
        stats = convert_folder(image_dir, out, labels, overrides, unlabelled)
    for problem in stats["problems"]:  # type: ignore[union-attr]
        click.echo(f"mafs: warning: {problem}", err=True)
    click.echo(
        f"wrote {out}: {stats['images']} images from {stats['sources']}; pixels {stats['pixels']}"
    )
