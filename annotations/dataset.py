"""Write a training dataset from annotated images: ``images/``, ``masks/`` (mafs class
ids), ``splits.json`` and ``stats.json`` (pixels per class), the layout ``mafs train`` reads."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from annotations.eiseg import Label, class_mapping, find_label_list, read_annotation, read_coco
from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.dataset.atomic import atomic_write_json, link_or_copy
from mafs_tools.dataset.labels import image_size, write_label_png
from mafs_tools.errors import DatasetError, MafsError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass(frozen=True)
class ConversionStats:
    """What :func:`convert_folder` wrote (also ``stats.json``)."""

    images: int
    sources: dict[str, int]
    """Annotation format -> images read from it."""
    pixels: dict[str, int]
    """Class name -> pixels of that class in the masks."""
    ignored_pixels: int
    problems: list[str]
    """One line per image that could not be converted."""


def convert_folder(
    image_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    labels: list[Label] | None = None,
    overrides: Mapping[str, int] | None = None,
    unlabelled: str = "ignore",
    val_every: int = 5,
) -> ConversionStats:
    """Convert every annotated image of ``image_dir``; returns the statistics written.

    ``labels`` default to what :func:`annotations.eiseg.find_label_list` finds; EISeg id 0
    (unlabelled) becomes 255 (``unlabelled='ignore'``) or ground (``'ground'``).
    """
    image_dir, out = Path(image_dir), Path(out)
    if labels is None:
        labels, _source = find_label_list(image_dir)
    coco = image_dir / "label" / "annotations.json"
    if coco.is_file():
        read_coco(coco)  # a broken shared file is an error, not a warning per image
    lut = class_mapping(labels, overrides)
    lut[0] = SemanticClass.GROUND if unlabelled == "ground" else IGNORE_INDEX
    images = sorted(
        p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
    )
    counts = np.zeros(256, dtype=np.int64)
    converted: list[str] = []
    problems: list[str] = []
    sources: dict[str, int] = {}
    for image in images:
        try:
            annotation = read_annotation(image, labels=labels)
        except MafsError as exc:
            problems.append(str(exc))
            continue
        width, height = image_size(image)
        if annotation.ids.shape != (height, width):
            problems.append(
                f"{image}: mask {annotation.ids.shape[::-1]} px, image {width}x{height}"
            )
            continue
        mask = lut[annotation.ids]
        write_label_png(out / "masks" / f"{image.stem}.png", mask)
        (out / "images").mkdir(parents=True, exist_ok=True)
        link_or_copy(image, out / "images" / image.name)
        counts += np.bincount(mask.reshape(-1), minlength=256)
        converted.append(image.stem)
        sources[annotation.source] = sources.get(annotation.source, 0) + 1
    if not converted:
        raise DatasetError(
            f"{image_dir}: no image could be converted ({'; '.join(problems[:3]) or 'no images'})"
        )
    val = converted[val_every - 1 :: val_every] or converted[-1:]
    atomic_write_json(
        out / "splits.json",
        {"train": [s for s in converted if s not in val] or converted, "val": val},
    )
    stats = ConversionStats(
        images=len(converted),
        sources=sources,
        pixels={SemanticClass(c).name.lower(): int(counts[c]) for c in range(7) if counts[c]},
        ignored_pixels=int(counts[IGNORE_INDEX]),
        problems=problems,
    )
    atomic_write_json(out / "stats.json", asdict(stats))
    return stats
