"""Atomic writers: write to a temporary file beside the target, fsync, then rename.

A reader never sees a half-written file under the final name, whatever interrupts the
writer. Every temporary file is created by :func:`tempfile.mkstemp` in the destination
folder (``O_CREAT | O_EXCL``: a fresh file with an unguessable name, never a symlink or a
file someone planted), and only that file is renamed or deleted. A write that fails for
the disk (full, quota, read-only) is an :class:`OutputError` naming the target, and the
temporary file is gone.
"""

from __future__ import annotations

import errno
import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

from mafs_tools.errors import InputError, OutputError

_DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)


def default_file_mode() -> int:
    """The permission bits a plain ``open()`` would give a new file (0o666 less umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def output_error(path: str | os.PathLike[str], exc: OSError) -> OutputError:
    """``exc`` (raised while writing ``path``) as one line naming the target."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno in _DISK_ERRORS:
        return OutputError(path, reason)
    return OutputError(path, reason, hint="")


def _is_write_error(exc: BaseException) -> bool:
    """An OSError of the write itself (no file named, or the disk), not one of the
    block's own reads, which names its file and passes through unchanged."""
    if not isinstance(exc, OSError) or isinstance(exc, OutputError):
        return False
    return exc.filename is None or exc.errno in _DISK_ERRORS


def _temporary(target: Path, suffix: str) -> tuple[int, Path]:
    """A new empty file beside ``target`` (``mkstemp``: exclusive, never a planted name)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    return fd, Path(name)


def _publish(tmp: Path, target: Path) -> None:
    os.chmod(tmp, default_file_mode())
    os.replace(tmp, target)


@contextmanager
def _publishing(tmp: Path, target: Path) -> Iterator[None]:
    """Rename ``tmp`` to ``target`` after the block; on any error delete ``tmp`` (a disk
    error becomes an :class:`OutputError` naming ``target``)."""
    try:
        yield
        _publish(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if _is_write_error(exc):
            raise output_error(target, exc) from None  # type: ignore[arg-type]
        raise


def _fresh(target: Path, suffix: str) -> tuple[int, Path]:
    try:
        return _temporary(target, suffix)
    except OSError as exc:
        raise output_error(target, exc) from None


@contextmanager
def atomic_open(path: str | os.PathLike[str]) -> Iterator[IO[bytes]]:
    """A binary handle on a fresh temporary file beside ``path``; on a clean exit it is
    fsynced and renamed to ``path``, on any error deleted. Disk errors become an
    :class:`OutputError` naming ``path``."""
    target = Path(path)
    fd, tmp = _fresh(target, ".part")
    with _publishing(tmp, target), os.fdopen(fd, "wb") as handle:
        yield handle
        handle.flush()
        os.fsync(handle.fileno())


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".part") -> Iterator[Path]:
    """The name of a fresh empty temporary file beside ``path`` (for a library that
    writes by name: ONNX, TorchScript, a video muxer); on a clean exit it is renamed to
    ``path``, on any error deleted. ``suffix`` keeps the extension a writer may insist
    on (``.part.onnx``)."""
    target = Path(path)
    fd, tmp = _fresh(target, suffix)
    os.close(fd)
    with _publishing(tmp, target):
        yield tmp


def _reserve(fd: int, size: int) -> None:
    """Allocate ``size`` bytes of ``fd`` on disk now (a full disk fails here, not as a
    SIGBUS when a memory map later touches a page that has no block)."""
    try:
        os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
            raise
        chunk = bytes(1 << 20)  # no fallocate here: write the zeros after what is there
        end = os.lseek(fd, 0, os.SEEK_END)
        while end < size:
            end += os.write(fd, chunk[: min(len(chunk), size - end)])


@contextmanager
def atomic_npy(
    path: str | os.PathLike[str], shape: tuple[int, ...], dtype: DTypeLike = np.uint8
) -> Iterator[np.memmap[Any, Any]]:
    """A writable memory map of a new ``.npy`` array of ``shape`` at a temporary file
    beside ``path``, its blocks allocated up front (a full disk is an
    :class:`OutputError` before any byte is mapped); on a clean exit it is flushed,
    fsynced and renamed to ``path``, on any error deleted."""
    target = Path(path)
    kind = np.dtype(dtype)
    header = {"descr": np.lib.format.dtype_to_descr(kind), "fortran_order": False}
    with atomic_open(target) as handle:
        np.lib.format.write_array_header_1_0(handle, {**header, "shape": tuple(shape)})
        handle.flush()
        offset = handle.tell()
        _reserve(handle.fileno(), offset + math.prod(shape) * kind.itemsize)
        array = np.memmap(handle, dtype=kind, mode="r+", offset=offset, shape=tuple(shape))
        try:
            yield array
            array.flush()
        finally:
            del array


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; parent folders are created."""
    with atomic_open(path) as handle:
        handle.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 text atomically (``\\n`` line endings); what UTF-8 cannot hold (the
    unpaired surrogates of a non-UTF-8 file name) is written as ``\\udcxx``."""
    return atomic_write_bytes(path, text.encode("utf-8", errors="backslashreplace"))


def _non_finite(obj: Any, where: str = "") -> str | None:
    """The key path of the first NaN or infinity inside ``obj`` (JSON has neither)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return where or "the value"
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, list | tuple):
        items = enumerate(obj)
    else:
        return None
    for key, value in items:
        found = _non_finite(value, f"{where}.{key}" if where else str(key))
        if found is not None:
            return found
    return None


def strict_json(obj: Any, indent: int | None = None) -> str:
    """``obj`` as RFC 8259 JSON: a NaN or infinity is a ValueError naming its key (write
    ``None`` for an undefined number, see :func:`finite_or_none`)."""
    try:
        return json.dumps(obj, indent=indent, ensure_ascii=False, allow_nan=False)
    except ValueError:
        raise ValueError(f"not JSON: {_non_finite(obj)} is not a finite number") from None


def json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinity (inside dicts, lists, tuples) replaced by None:
    for results where a number can be undefined (a run that never converged)."""
    if isinstance(obj, float):
        return finite_or_none(obj)
    if isinstance(obj, dict):
        return {key: json_safe(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(value) for value in obj]
    return obj


def finite_or_none(value: float) -> float | None:
    """``value``, or None (JSON null) when it is NaN or infinite: an undefined number."""
    return float(value) if math.isfinite(value) else None


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write pretty-printed, strict JSON (:func:`strict_json`) atomically."""
    return atomic_write_text(path, strict_json(obj, indent=2) + "\n")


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
