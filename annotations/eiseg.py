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
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from annotations.coco import CocoFile, Region, decode_rle, polygon, read_coco
from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.dataset.labels import check_image_pixels
from mafs_tools.errors import FormatError, MissingFileError


@dataclass(frozen=True)
class Label:
    """One EISeg label: the id painted into masks (1..255), its name and RGB colour
    (None when the source lists names only, as LabelMe's ``labels.txt`` does)."""

    id: int
    name: str
    colour: tuple[int, int, int] | None


@dataclass(frozen=True)
class LabelledImage:
    """An image and its mask of EISeg label ids (0 = unlabelled), with where it came from."""

    image: Path
    ids: NDArray[np.uint8]
    source: str


def _label(path: Path, where: str, label_id: object, name: object, colour: object) -> Label:
    if not isinstance(label_id, int) or isinstance(label_id, bool) or not 1 <= label_id <= 255:
        raise FormatError(f"{path}{where}: label id must be an integer in 1..255, got {label_id!r}")
    if not isinstance(name, str) or not name.strip():
        raise FormatError(f"{path}{where}: label name must be a non-empty string, got {name!r}")
    if colour is None:
        return Label(label_id, name, None)
    if not (
        isinstance(colour, (list, tuple))
        and len(colour) == 3
        and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in colour)
    ):
        raise FormatError(f"{path}{where}: colour must be three integers in 0..255, got {colour!r}")
    return Label(label_id, name, (colour[0], colour[1], colour[2]))


def read_label_list(path: str | os.PathLike[str]) -> list[Label]:
    """EISeg's label list, in either format it writes:

    * the saved label list: ``<id> <name> <r> <g> <b>`` per line;
    * LabelMe's ``labels.txt``: ``__ignore__`` (and optionally ``_background_``), then one
      name a line. It carries no ids: the names get ids 1..N in list order, which is
      what EISeg assigns when labels are added one after another.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "EISeg label list")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a UTF-8 text file") from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise FormatError(f"{path}: empty label list")
    if lines[0][1].strip() == "__ignore__" or all(len(line.split()) == 1 for _, line in lines):
        names = [
            line.strip() for _, line in lines if line.strip() not in ("__ignore__", "_background_")
        ]
        return [Label(i, name, None) for i, name in enumerate(names, start=1)]
    labels: list[Label] = []
    for number, line in lines:
        parts = line.split()
        if len(parts) != 5:
            raise FormatError(
                f"{path}:{number}: expected '<id> <name> <r> <g> <b>', got {line.strip()!r}"
            )
        try:
            numbers = [int(parts[0]), int(parts[2]), int(parts[3]), int(parts[4])]
        except ValueError:
            raise FormatError(f"{path}:{number}: id and colour must be integers") from None
        label = _label(path, f":{number}", numbers[0], parts[1], numbers[1:])
        earlier = next((other for other in labels if other.id == label.id), None)
        if earlier is not None:
            raise FormatError(
                f"{path}:{number}: label id {label.id} is listed twice ({earlier.name} and "
                f"{label.name}); each id needs one name"
            )
        labels.append(label)
    return labels


def coco_labels(path: Path) -> list[Label]:
    """The label list held by a COCO file's categories (id, name, colour)."""
    return [
        _label(path, f" category {c.get('id')!r}", c.get("id"), c.get("name"), c.get("color"))
        for c in read_coco(path).categories
    ]


def labelme_labels(folder: Path) -> list[Label]:
    """Names of the shapes in LabelMe JSON files (``label/labelme/*.json``), ids 1..N in
    the order they first appear (files sorted by name)."""
    names: list[str] = []
    for path in sorted(folder.glob("*.json")):
        for shape in _labelme_shapes(path):
            if shape["label"] not in names:
                names.append(shape["label"])
    return [Label(i, name, None) for i, name in enumerate(names, start=1)]


def _labelme_shapes(path: Path) -> list[dict[str, Any]]:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc})") from None
    shapes = obj.get("shapes") if isinstance(obj, dict) else None
    if not isinstance(shapes, list) or not all(
        isinstance(s, dict)
        and isinstance(s.get("label"), str)
        and isinstance(s.get("points"), list)
        for s in shapes
    ):
        raise FormatError(f"{path}: a LabelMe file has a list of shapes with label and points")
    return shapes


def find_label_list(image_dir: Path) -> tuple[list[Label], Path]:
    """The label list of an EISeg folder, from wherever EISeg left it (first found):
    a saved ``<id> <name> <r> <g> <b>`` list (``label/labels.txt``, ``labels.txt``), the
    categories of ``label/annotations.json``, a LabelMe ``labels.txt`` (names only), or
    the shape names of ``label/labelme/*.json``. Returns the labels and their source."""
    label_dir = image_dir / "label"
    names_only: tuple[list[Label], Path] | None = None
    for candidate in (label_dir / "labels.txt", image_dir / "labels.txt"):
        if candidate.is_file():
            labels = read_label_list(candidate)
            if labels and all(label.colour is not None for label in labels):
                return labels, candidate
            names_only = names_only or (labels, candidate)
    coco = label_dir / "annotations.json"
    if coco.is_file():
        labels = coco_labels(coco)
        if labels:
            return labels, coco
    if names_only is not None and names_only[0]:
        return names_only
    labelme = label_dir / "labelme"
    if (labelme / "labels.txt").is_file():
        labels = read_label_list(labelme / "labels.txt")
        if labels:
            return labels, labelme / "labels.txt"
    if labelme.is_dir():
        labels = labelme_labels(labelme)
        if labels:
            return labels, labelme
    raise MissingFileError(
        label_dir / "labels.txt",
        "EISeg label list (nor label/annotations.json categories, nor label/labelme/); "
        "pass --labels FILE",
    )


def _from_pseudo(path: Path, labels: list[Label] | None) -> NDArray[np.uint8]:
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None  # limited explicitly by check_image_pixels
    with Image.open(path) as image:
        check_image_pixels(path, image.size)
        if image.mode == "P":  # PaddleSeg develop: pixel values are the ids; ignore the palette
            return np.asarray(image, dtype=np.uint8)
        rgb = np.asarray(image.convert("RGB"))
    if not labels:
        raise FormatError(
            f"{path}: an RGB pseudo-colour mask needs the label list (--labels) to map colours to ids"
        )
    ids = np.zeros(rgb.shape[:2], dtype=np.uint8)
    matched = np.all(rgb == 0, axis=2)  # black is unlabelled
    coloured = [label for label in labels if label.colour is not None]
    if not coloured:
        raise FormatError(
            f"{path}: the label list names no colours, so an RGB pseudo-colour mask cannot be "
            "read; pass --labels with a saved EISeg label list"
        )
    for label in coloured:
        where = np.all(rgb == np.asarray(label.colour, dtype=np.uint8), axis=2)
        ids[where] = label.id
        matched |= where
    if not matched.all():
        colours = np.unique(rgb[~matched].reshape(-1, 3), axis=0)[:5].tolist()
        raise FormatError(
            f"{path}: {int((~matched).sum())} pixels have colours of no label, e.g. {colours}"
        )
    return ids


def _fill(shape: tuple[int, int], regions: list[Region]) -> NDArray[np.uint8]:
    """Paint validated regions in order (later ones win, as EISeg's label-list order does).

    Polygons are filled with OpenCV's ``fillPoly`` on rounded vertices (every EISeg format
    that holds polygons is painted the same way, so the COCO, 0.5 and LabelMe files of one
    image give one mask); pycocotools' polygon rasteriser puts edge pixels elsewhere (it
    agreed with this fill on 97.6 % of a test set's pixels), so it decodes RLE regions only."""
    import cv2

    ids = np.zeros(shape, dtype=np.uint8)
    for region in regions:
        if isinstance(region.shape, dict):
            ids[decode_rle(region.shape, shape)] = region.label_id
            continue
        pts = np.round(region.shape).astype(np.int32)
        if len(pts) >= 3:
            cv2.fillPoly(ids, [pts], region.label_id)
    return ids


def _in_list_order(regions: list[Region], labels: list[Label] | None) -> list[Region]:
    """Regions sorted by their label's position in the label list (stable)."""
    order = {label.id: index for index, label in enumerate(labels or [])}
    return sorted(regions, key=lambda region: order.get(region.label_id, region.label_id))


def _from_coco(image: Path, coco: CocoFile, labels: list[Label] | None) -> LabelledImage | None:
    """The COCO mask of ``image`` (None: the file does not list it); the size the file
    declares must be the image's own."""
    from mafs_tools.dataset.labels import image_size

    entry = coco.images.get(image.name)
    if entry is None:
        return None
    width, height = image_size(image)
    if (entry.width, entry.height) != (width, height):
        raise FormatError(
            f"{coco.path}: image {image.name!r} is {width}x{height} px but the file says "
            f"{entry.width}x{entry.height}"
        )
    regions = _in_list_order(list(entry.regions), labels)
    return LabelledImage(image, _fill((height, width), regions), "coco")


def _polygons(
    path: Path, items: list[tuple[int, Any]], image: Path, labels: list[Label] | None
) -> NDArray[np.uint8]:
    """The mask of (label id, points) polygons of an EISeg 0.5 or LabelMe file."""
    from mafs_tools.dataset.labels import image_size

    width, height = image_size(image)
    regions = [
        Region(label_id, polygon(f"{path}: shape {n}", points, (height, width)))
        for n, (label_id, points) in enumerate(items, start=1)
    ]
    return _fill((height, width), _in_list_order(regions, labels))


def read_annotation(
    image: str | os.PathLike[str],
    label_dir: str | os.PathLike[str] | None = None,
    labels: list[Label] | None = None,
    coco: CocoFile | None = None,
) -> LabelledImage:
    """The EISeg annotation of ``image`` (default folder: ``<image folder>/label/``);
    ``coco``: that folder's ``annotations.json`` when the caller parsed it already."""
    from mafs_tools.dataset.labels import decode_image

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
    coco_path = folder / "annotations.json"
    if coco is None and coco_path.is_file():
        coco = read_coco(coco_path)
    found = _from_coco(image, coco, labels) if coco is not None else None
    if found is not None:
        return found
    native = folder / f"{stem}.json"
    if native.is_file():
        items = _native_polygons(native)
        return LabelledImage(image, _polygons(native, items, image, labels), "eiseg-0.5-json")
    labelme = folder / "labelme" / f"{stem}_labelme.json"
    if labelme.is_file():
        by_name = {label.name: label.id for label in labels or []}
        polygons = []
        for labelme_shape in _labelme_shapes(labelme):
            name = labelme_shape["label"]
            if name not in by_name:
                raise FormatError(f"{labelme}: shape label {name!r} is in no label list")
            polygons.append((by_name[name], labelme_shape["points"]))
        return LabelledImage(image, _polygons(labelme, polygons, image, labels), "labelme")
    raise MissingFileError(folder / f"{stem}.png", f"EISeg annotation of {image.name}")


def _native_polygons(path: Path) -> list[tuple[int, Any]]:
    """(label id, points) of an EISeg 0.5 ``<stem>.json``."""
    try:
        items = json.loads(path.read_text(encoding="utf-8"), parse_constant=lambda c: math.nan)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(items, list) or not all(
        isinstance(i, dict) and isinstance(i.get("labelIdx"), int) and "points" in i for i in items
    ):
        raise FormatError(f"{path}: an EISeg 0.5 annotation is a JSON list of polygons")
    bad = [
        i["labelIdx"]
        for i in items
        if isinstance(i["labelIdx"], bool) or not 1 <= i["labelIdx"] <= 255
    ]
    if bad:
        raise FormatError(f"{path}: labelIdx {bad[0]!r} is not a label id in 1..255")
    return [(int(item["labelIdx"]), item["points"]) for item in items]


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
    names = {label.name.lower() for label in labels}
    unknown = sorted(set(overrides or {}) - names)
    if unknown:
        raise FormatError(
            f"--map {unknown[0]}=...: no label is named {unknown[0]!r} (labels: "
            f"{', '.join(sorted(names))})"
        )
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
