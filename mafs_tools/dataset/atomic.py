"""Atomic writers: write to a temporary file beside the target, fsync, then rename.

A reader never sees a half-written file under the final name, whatever interrupts the
writer.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import InputError


def default_file_mode() -> int:
    """The permission bits a plain ``open()`` would give a new file (0o666 less umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; parent folders are created."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp_name, default_file_mode())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 text atomically (``\\n`` line endings)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write pretty-printed JSON atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, ensure_ascii=False) + "\n")


def encode_image(
    path: str | os.PathLike[str], image: NDArray[np.uint8], quality: int = 95
) -> bytes:
    """Encode an image for ``path``'s extension (.png, .jpg/.jpeg); RGB channel order."""
    import cv2

    suffix = Path(path).suffix.lower()
    array = np.ascontiguousarray(image)
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR).astype(np.uint8, copy=False)
    if suffix == ".png":
        ok, buffer = cv2.imencode(".png", array, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    elif suffix in (".jpg", ".jpeg"):
        ok, buffer = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        raise InputError(f"{path}: unsupported image extension {suffix!r}: use .png or .jpg")
    if not ok:
        raise InputError(f"{path}: could not encode image of shape {array.shape}")
    return buffer.tobytes()


def atomic_write_image(
    path: str | os.PathLike[str], image: NDArray[np.uint8], quality: int = 95
) -> Path:
    """Write an RGB or single-channel uint8 image atomically (PNG or JPEG by extension)."""
    return atomic_write_bytes(path, encode_image(path, image, quality))


def link_or_copy(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Hard-link ``source`` to ``target`` (large read-only rasters), or copy when the
    file system refuses. Writers replace files by rename, so a link never gets edited.
    A target that already is ``source`` (the same path, or a link to it) is left alone:
    unlinking it would delete the source."""
    import shutil

    target = Path(target)
    if os.path.lexists(target) and os.path.exists(source) and os.path.samefile(source, target):
        return target
    target.unlink(missing_ok=True)
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)
    return target
