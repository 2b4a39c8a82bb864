"""Write a training dataset from annotated images: ``images/``, ``masks/`` (mafs class
ids), ``splits.json`` and ``stats.json`` (pixels per class), the layout ``mafs train`` reads."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from annotations.coco import CocoFile, read_coco
from annotations.eiseg import (
    Label,
    LabelledImage,
    class_mapping,
    find_label_list,
    read_annotation,
)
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


def annotated_images(image_dir: Path, out: Path) -> list[Path]:
    """The images of ``image_dir`` (sorted), refusing two of one stem (``a.jpg`` and
    ``a.png`` would share ``masks/a.png`` and one split entry)."""
    from mafs_tools.dataset.guard import check_distinct_outputs

    images = sorted(
        p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
    )
    check_distinct_outputs((image, out / "masks" / f"{image.stem}.png") for image in images)
    return images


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
    (unlabelled) becomes 255 (``unlabelled='ignore'``) or ground (``'ground'``). The COCO
    file, the label list and the image names are checked before anything is written.
    """
    image_dir, out = Path(image_dir), Path(out)
    if labels is None:
        labels, _source = find_label_list(image_dir)
    coco_path = image_dir / "label" / "annotations.json"
    coco = read_coco(coco_path) if coco_path.is_file() else None  # one error, not one per image
    lut = class_mapping(labels, overrides)
    lut[0] = SemanticClass.GROUND if unlabelled == "ground" else IGNORE_INDEX
    images = annotated_images(image_dir, out)
    counts = np.zeros(256, dtype=np.int64)
    converted: list[str] = []
    problems: list[str] = []
    sources: dict[str, int] = {}
    for image in images:
        try:
            mask = _mask(image, labels, coco, lut)
        except MafsError as exc:
            problems.append(str(exc))
            continue
        write_label_png(out / "masks" / f"{image.stem}.png", mask.ids)
        (out / "images").mkdir(parents=True, exist_ok=True)
        link_or_copy(image, out / "images" / image.name)
        counts += np.bincount(mask.ids.reshape(-1), minlength=256)
        converted.append(image.stem)
        sources[mask.source] = sources.get(mask.source, 0) + 1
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


def _mask(
    image: Path, labels: list[Label], coco: CocoFile | None, lut: NDArray[np.uint8]
) -> LabelledImage:
    """The mafs class-id mask of ``image`` (as a :class:`LabelledImage`), checked to have
    the image's size."""
    annotation = read_annotation(image, labels=labels, coco=coco)
    width, height = image_size(image)
    if annotation.ids.shape != (height, width):
        raise DatasetError(f"{image}: mask {annotation.ids.shape[::-1]} px, image {width}x{height}")
    return LabelledImage(image, lut[annotation.ids], annotation.source)
