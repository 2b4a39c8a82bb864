"""Label PNGs: single-channel uint8 class ids (``map/label.png``, ``route/labels/*.png``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import SCHEMA_CLASSES, allowed_values
from mafs_tools.dataset.atomic import atomic_write_image
from mafs_tools.errors import DatasetError, MissingFileError

DEFAULT_MAX_IMAGE_PIXELS = 1 << 28
"""Largest image decoded, pixels (268 Mpx, e.g. 16384 x 16384; 805 MB as RGB). Raise it
with the environment variable ``MAFS_MAX_IMAGE_PIXELS``."""


def max_image_pixels() -> int:
    """The pixel limit of :func:`decode_image`: ``MAFS_MAX_IMAGE_PIXELS`` or the default."""
    value = os.environ.get("MAFS_MAX_IMAGE_PIXELS", "")
    return int(value) if value.isdigit() else DEFAULT_MAX_IMAGE_PIXELS


def check_image_pixels(path: Path, size: tuple[int, int]) -> None:
    limit = max_image_pixels()
    if size[0] * size[1] > limit:
        raise DatasetError(
            f"{path}: {size[0]}x{size[1]} px is over the image limit of {limit} px "
            f"({size[0] * size[1] / 1e6:.0f} Mpx > {limit / 1e6:.0f} Mpx); set "
            "MAFS_MAX_IMAGE_PIXELS to raise it"
        )


def decode_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Fully decode an image file with Pillow (truncated files raise), refusing images over
    :func:`max_image_pixels` before decoding. Returns (H, W[, C])."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "image")
    Image.MAX_IMAGE_PIXELS = None  # the explicit limit below replaces Pillow's warning/error
    try:
        with Image.open(path) as image:
            check_image_pixels(path, image.size)
            image.load()
            if image.mode == "P":
                return np.asarray(image)  # palette indices are the values
            if image.mode not in ("L", "RGB", "RGBA", "I;16", "I"):
                image = image.convert("RGB")
            return np.asarray(image)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise DatasetError(f"{path}: cannot decode image ({exc})") from None


def image_size(path: str | os.PathLike[str]) -> tuple[int, int]:
    """(width, height) from the image header, without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = None  # sizes are read from the header; decode_image limits
    try:
        with Image.open(path) as image:
            return image.size
    except FileNotFoundError:
        raise MissingFileError(path, "image") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise DatasetError(f"{path}: cannot read image header ({exc})") from None


def read_label_png(path: str | os.PathLike[str], schema: str | None = None) -> NDArray[np.uint8]:
    """Read a label PNG as (H, W) uint8 class ids, optionally checking the values' schema."""
    labels = decode_image(path)
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise DatasetError(
            f"{path}: a label image must be single-channel 8-bit, got shape {labels.shape} "
            f"{labels.dtype}"
        )
    if schema is not None:
        bad = label_values_outside(labels, schema)
        if bad:
            raise DatasetError(f"{path}: values {bad} are not {schema} class ids")
    return labels


def present_values(labels: NDArray[np.uint8]) -> NDArray[np.intp]:
    """Sorted values that occur in the uint8 array ``labels``. Counted in strips of 8 M
    values: ``np.bincount`` widens its input to int64, 8 bytes per pixel (3.2 GB for a
    10 km map at 0.5 m/px at once)."""
    flat = labels.reshape(-1)
    counts = np.zeros(256, dtype=np.int64)
    step = 1 << 23
    for start in range(0, flat.size, step):
        counts += np.bincount(flat[start : start + step], minlength=256)
    return np.flatnonzero(counts)


def label_values_outside(labels: NDArray[np.uint8], schema: str) -> list[int]:
    """Sorted label values present in ``labels`` that ``schema`` does not allow."""
    present = present_values(labels)
    table = allowed_values(schema)
    return [int(v) for v in present if not table[v]]


def write_label_png(path: str | os.PathLike[str], labels: NDArray[np.uint8]) -> Path:
    """Write (H, W) uint8 class ids as a grayscale PNG atomically."""
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise DatasetError(
            f"{path}: labels must be (H, W) uint8, got {labels.shape} {labels.dtype}"
        )
    return atomic_write_image(path, labels)


__all__ = [
    "SCHEMA_CLASSES",
    "check_image_pixels",
    "decode_image",
    "image_size",
    "label_values_outside",
    "present_values",
    "read_label_png",
    "write_label_png",
]
