"""EISeg's COCO ``annotations.json``, parsed once into a validated :class:`CocoFile`.

Every check happens here, before a mask is allocated, and each failure is one line
naming the file and the image, category or annotation: image ids and file names unique;
width and height positive whole numbers within the decoder's pixel limit
(``MAFS_MAX_IMAGE_PIXELS``); category ids whole numbers in 1..255 (uint8 label ids),
unique; every annotation names a listed image and category; a polygon is an even number
of finite coordinates on its image (:data:`EDGE_PX` of slack); an RLE
region has the image's size and run lengths that cover it exactly (compressed ``counts``
strings are decoded once to check them).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.labels import max_image_pixels
from mafs_tools.errors import FormatError

EDGE_PX = 1.0
"""How far outside its image a polygon vertex may lie, px (annotation tools round)."""

Polygon = NDArray[np.float64]
"""(K, 2) float64 vertices (x, y) in pixels, K >= 3."""
Rle = dict[str, Any]
"""A COCO RLE region ``{"counts": str | list[int], "size": [height, width]}``."""


@dataclass(frozen=True)
class Region:
    """One region to paint with EISeg label id ``label_id``: a polygon or an RLE."""

    label_id: int
    shape: Polygon | Rle


@dataclass(frozen=True)
class CocoImage:
    """An image of the COCO file: its declared size (px) and its regions in file order."""

    file_name: str
    width: int
    height: int
    regions: tuple[Region, ...]


@dataclass(frozen=True)
class CocoFile:
    """A validated COCO file: images by file name, categories as the file lists them."""

    path: Path
    images: dict[str, CocoImage]
    categories: tuple[dict[str, Any], ...]


def _whole(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


def _name(item: object) -> str:
    if isinstance(item, dict):
        return repr(item.get("id", item.get("file_name", "?")))
    return repr(item)


def polygon(where: str, values: Any, size: tuple[int, int]) -> Polygon:
    """The (K, 2) vertices of a polygon given flat (``[x1, y1, ...]``, COCO) or as points
    (``[[x, y], ...]``, EISeg 0.5 and LabelMe), checked: x, y pairs, finite, on the
    ``(height, width)`` image (:data:`EDGE_PX` of slack). ``where`` names it in errors."""
    flat = values
    if isinstance(values, list) and values and all(isinstance(p, list) for p in values):
        if not all(len(p) == 2 for p in values):
            raise FormatError(f"{where}: polygon points must be [x, y] pairs")
        flat = [v for p in values for v in p]
    if not isinstance(flat, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in flat
    ):
        raise FormatError(f"{where}: a polygon is a list of numbers x1, y1, x2, y2, ...")
    if len(flat) % 2:
        raise FormatError(f"{where}: polygon has {len(flat)} coordinates; they are x, y pairs")
    vertices = np.asarray(flat, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(vertices).all():
        raise FormatError(f"{where}: polygon has a coordinate that is NaN or infinite")
    height, width = size
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    if low.min() < -EDGE_PX or high[0] > width + EDGE_PX or high[1] > height + EDGE_PX:
        raise FormatError(
            f"{where}: polygon spans x {low[0]:g}..{high[0]:g}, y {low[1]:g}..{high[1]:g}, "
            f"off its {width}x{height} px image"
        )
    return vertices


def _rle(where: str, segment: dict[str, Any], size: tuple[int, int]) -> Rle:
    counts = segment.get("counts")
    height, width = size
    if segment.get("size") != [height, width]:
        raise FormatError(
            f"{where}: RLE size {segment.get('size')!r} is not the image's [{height}, {width}]"
        )
    if isinstance(counts, list):
        if not all(_whole(v) and v >= 0 for v in counts) or sum(counts) != height * width:
            raise FormatError(
                f"{where}: RLE run lengths must be whole numbers >= 0 covering the image's "
                f"{height * width} px exactly (they sum to "
                f"{sum(v for v in counts if _whole(v))})"
            )
        return {"counts": counts, "size": [height, width]}
    if not isinstance(counts, str):
        raise FormatError(f"{where}: RLE counts must be a string or a list of run lengths")
    rle = {"counts": counts, "size": [height, width]}
    try:
        decode_rle(rle, size)
    except ValueError:
        raise FormatError(
            f"{where}: RLE counts string does not decode to a {width}x{height} px mask"
        ) from None
    return rle


def decode_rle(rle: Rle, shape: tuple[int, int]) -> NDArray[np.bool_]:
    """(H, W) mask of a COCO RLE, compressed (``counts`` a string) or not (a list)."""
    from pycocotools import mask as coco_mask

    height, width = shape
    if isinstance(rle["counts"], list):
        rle = coco_mask.frPyObjects(rle, height, width)
    elif isinstance(rle["counts"], str):
        rle = {"counts": rle["counts"].encode("ascii", "replace"), "size": rle["size"]}
    with warnings.catch_warnings():  # pycocotools 2.0.x and numpy 2's copy= keyword
        warnings.simplefilter("ignore", DeprecationWarning)
        return np.asarray(coco_mask.decode(rle), dtype=bool)


def _images(path: Path, items: list[Any]) -> dict[object, tuple[str, int, int]]:
    """Image id -> (file name, width, height), every entry checked."""
    limit = max_image_pixels()
    found: dict[object, tuple[str, int, int]] = {}
    names: dict[str, object] = {}
    for image in items:
        for key in ("id", "width", "height", "file_name"):
            if not isinstance(image, dict) or key not in image:
                raise FormatError(f"{path}: image {_name(image)} has no {key}")
        key, name = image["id"], image["file_name"]
        width, height = image["width"], image["height"]
        if not isinstance(name, str) or not name or not isinstance(key, (int, str)):
            raise FormatError(f"{path}: image {_name(image)}: id and file_name are required")
        if not (_whole(width) and _whole(height) and width > 0 and height > 0):
            raise FormatError(f"{path}: image {name!r}: width and height must be whole px > 0")
        if width * height > limit:
            raise FormatError(
                f"{path}: image {name!r} declares {width}x{height} px, over the image limit "
                f"of {limit} px; set MAFS_MAX_IMAGE_PIXELS to raise it"
            )
        if key in found or isinstance(key, bool):
            raise FormatError(f"{path}: image id {key!r} is listed twice (or is not an id)")
        if name in names:
            raise FormatError(
                f"{path}: file_name {name!r} is listed twice (image ids {names[name]!r} and "
                f"{key!r}); one image has one entry: merge them"
            )
        found[key], names[name] = (name, width, height), key
    return found


def _categories(path: Path, items: list[Any]) -> tuple[dict[str, Any], ...]:
    seen: dict[int, object] = {}
    for category in items:
        if not isinstance(category, dict):
            raise FormatError(f"{path}: category {_name(category)} is not an object")
        key = category.get("id")
        if not _whole(key) or not 1 <= key <= 255:
            raise FormatError(
                f"{path}: category {category.get('name')!r} has id {key!r}; label ids are "
                "whole numbers in 1..255 (0 is unlabelled)"
            )
        if key in seen:
            raise FormatError(
                f"{path}: category id {key} is listed twice ({seen[key]!r} and "
                f"{category.get('name')!r}); each id needs one name"
            )
        seen[key] = category.get("name")
    return tuple(items)


def _regions(
    path: Path, ann: dict[str, Any], size: tuple[int, int], categories: set[int]
) -> list[Region]:
    where = f"{path}: annotation {_name(ann)}"
    label = ann.get("category_id")
    if not _whole(label) or not 1 <= label <= 255:
        raise FormatError(f"{where}: category_id {label!r} is not a label id in 1..255")
    if categories and label not in categories:
        raise FormatError(
            f"{where}: category_id {label}, which no category lists (known: {sorted(categories)})"
        )
    segments = ann.get("segmentation", [])
    if isinstance(segments, dict):
        return [Region(label, _rle(where, segments, size))]
    if not isinstance(segments, list):
        raise FormatError(f"{where}: segmentation must be polygon lists or an RLE")
    return [Region(label, polygon(where, seg, size)) for seg in segments if seg != []]


def read_coco(path: Path) -> CocoFile:
    """Parse and validate EISeg's COCO ``annotations.json`` (see the module)."""
    try:
        coco = json.loads(path.read_text(encoding="utf-8"), parse_constant=lambda c: math.nan)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(coco, dict):
        raise FormatError(f"{path}: a COCO file is a JSON object")
    for key in ("images", "annotations", "categories"):
        if not isinstance(coco.get(key, []), list):
            raise FormatError(f"{path}: {key} must be a list")
    images = _images(path, coco.get("images", []))
    categories = _categories(path, coco.get("categories", []))
    known = {int(c["id"]) for c in categories}
    regions: dict[object, list[Region]] = {key: [] for key in images}
    for ann in coco.get("annotations", []):
        image_id = ann.get("image_id") if isinstance(ann, dict) else None
        if not isinstance(image_id, (int, str)) or image_id not in images:
            raise FormatError(f"{path}: annotation {_name(ann)} names no listed image")
        _, width, height = images[image_id]
        regions[image_id] += _regions(path, ann, (height, width), known)
    by_name = {
        name: CocoImage(name, width, height, tuple(regions[key]))
        for key, (name, width, height) in images.items()
    }
    return CocoFile(path, by_name, categories)
