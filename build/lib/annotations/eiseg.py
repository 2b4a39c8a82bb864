"""EISeg annotations -> mafs class-id masks (``mafs annotations convert``).

EISeg writes, per image, into ``<image folder>/label/`` (see ``docs/eiseg-formats.md``):
a grayscale mask ``<stem>.png`` (pixel = label id, 0 unlabelled), a pseudo-colour
``<stem>_pseudo.png`` (RGB colours in EISeg 1.1.1 / 0.5; a palette PNG whose *pixel
values* are ids in PaddleSeg ``develop``), one COCO ``annotations.json`` of polygons,
optionally LabelMe JSON, and in EISeg 0.5 a native ``<stem>.json`` polygon list.
:func:`read_annotation` reads whichever is there (in that order of trust) into one
:class:`LabelledImage`; :func:`to_mafs_ids` maps label ids to mafs class ids by name.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.errors import FormatError, MissingFileError


@dataclass(frozen=True)
class Label:
    id: int
    name: str
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class LabelledImage:
    """An image and its mask of EISeg label ids (0 = unlabelled), with where it came from."""

    image: Path
    ids: NDArray[np.uint8]
    source: str


def read_label_list(path: str | os.PathLike[str]) -> list[Label]:
    """EISeg's label list: ``<id> <name> <r> <g> <b>`` per line."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "EISeg label list")
    labels = []
    for number, line in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 5:
            raise FormatError(
                f"{path}:{number}: expected '<id> <name> <r> <g> <b>', got {line.strip()!r}"
            )
        try:
            labels.append(
                Label(int(parts[0]), parts[1], (int(parts[2]), int(parts[3]), int(parts[4])))
            )
        except ValueError:
            raise FormatError(f"{path}:{number}: id and colour must be integers") from None
    return labels


def _from_pseudo(path: Path, labels: list[Label] | None) -> NDArray[np.uint8]:
    from PIL import Image

    with Image.open(path) as image:
        if image.mode == "P":  # PaddleSeg develop: pixel values are the ids; ignore the palette
            return np.asarray(image, dtype=np.uint8)
        rgb = np.asarray(image.convert("RGB"))
    if not labels:
        raise FormatError(
            f"{path}: an RGB pseudo-colour mask needs the label list (--labels) to map colours to ids"
        )
    ids = np.zeros(rgb.shape[:2], dtype=np.uint8)
    matched = np.all(rgb == 0, axis=2)  # black is unlabelled
    for label in labels:
        where = np.all(rgb == np.asarray(label.colour, dtype=np.uint8), axis=2)
        ids[where] = label.id
        matched |= where
    if not matched.all():
        colours = np.unique(rgb[~matched].reshape(-1, 3), axis=0)[:5].tolist()
        raise FormatError(
            f"{path}: {int((~matched).sum())} pixels have colours of no label, e.g. {colours}"
        )
    return ids


def _fill(
    shape: tuple[int, int], polygons: list[tuple[int, list[list[float]]]]
) -> NDArray[np.uint8]:
    """Paint polygons in order (later ones win, as EISeg's label-list order does)."""
    import cv2

    ids = np.zeros(shape, dtype=np.uint8)
    for label_id, points in polygons:
        pts = np.round(np.asarray(points, dtype=np.float64).reshape(-1, 2)).astype(np.int32)
        if len(pts) >= 3:
            cv2.fillPoly(ids, [pts], int(label_id))
    return ids


def _coco_polygons(
    coco: dict, file_name: str, order: Mapping[int, int]
) -> tuple[tuple[int, int], list] | None:
    images = {img["file_name"]: img for img in coco.get("images", [])}
    image = images.get(file_name)
    if image is None:
        return None
    polygons = []
    for ann in coco.get("annotations", []):
        if ann.get("image_id") != image["id"]:
            continue
        for segment in ann.get("segmentation", []):
            polygons.append((int(ann["category_id"]), segment))
    polygons.sort(key=lambda item: order.get(item[0], item[0]))
    return (int(image["height"]), int(image["width"])), polygons


def read_annotation(
    image: str | os.PathLike[str],
    label_dir: str | os.PathLike[str] | None = None,
    labels: list[Label] | None = None,
) -> LabelledImage:
    """The EISeg annotation of ``image`` (default folder: ``<image folder>/label/``)."""
    from mafs_tools.dataset.labels import decode_image, image_size

    image = Path(image)
    folder = Path(label_dir) if label_dir else image.parent / "label"
    stem = image.stem
    gray = folder / f"{stem}.png"
    if gray.is_file():
        ids = decode_image(gray)
        if ids.ndim == 2:
            return LabelledImage(image, ids.astype(np.uint8), "grayscale")
    pseudo = folder / f"{stem}_pseudo.png"
    if pseudo.is_file():
        return LabelledImage(image, _from_pseudo(pseudo, labels), "pseudo-colour")
    order = {label.id: index for index, label in enumerate(labels or [])}
    coco_path = folder / "annotations.json"
    if coco_path.is_file():
        coco = json.loads(coco_path.read_text(encoding="utf-8"))
        found = _coco_polygons(coco, image.name, order)
        if found is not None:
            shape, polygons = found
            return LabelledImage(image, _fill(shape, polygons), "coco")
    native = folder / f"{stem}.json"
    if native.is_file():
        items = json.loads(native.read_text(encoding="utf-8"))
        if not isinstance(items, list):
            raise FormatError(f"{native}: an EISeg 0.5 annotation is a JSON list of polygons")
        width, height = image_size(image)
        polygons = [(int(item["labelIdx"]), item["points"]) for item in items]
        polygons.sort(key=lambda item: order.get(item[0], item[0]))
        return LabelledImage(image, _fill((height, width), polygons), "eiseg-0.5-json")
    raise MissingFileError(folder / f"{stem}.png", f"EISeg annotation of {image.name}")


_NAME_TO_CLASS: list[tuple[str, SemanticClass]] = [
    (r"roof|rooftop", SemanticClass.ROOF),
    (r"wall|building|house", SemanticClass.BUILDING),
    (r"road|street|pavement|parking", SemanticClass.ROAD),
    (r"veg|tree|grass|forest|park|plant", SemanticClass.VEGETATION),
    (r"vehicle|car|truck|bus", SemanticClass.VEHICLE),
    (r"water|river|lake|sea|pond", SemanticClass.WATER),
    (r"ground|other|background|soil|bare", SemanticClass.GROUND),
]


def class_mapping(
    labels: list[Label], overrides: Mapping[str, int] | None = None
) -> NDArray[np.uint8]:
    """(256,) lookup: EISeg label id -> mafs class id, by label name (``overrides`` first);
    id 0 (unlabelled) and unknown ids -> 255 (ignore). Raises on a name it cannot place."""
    lut = np.full(256, IGNORE_INDEX, dtype=np.uint8)
    for label in labels:
        name = label.name.lower()
        if overrides and name in overrides:
            lut[label.id] = overrides[name]
            continue
        for pattern, cls in _NAME_TO_CLASS:
            if re.search(pattern, name):
                lut[label.id] = int(cls)
                break
        else:
            raise FormatError(
                f"label {label.name!r} (id {label.id}) matches no mafs class; pass --map {name}=ID"
            )
    return lut
