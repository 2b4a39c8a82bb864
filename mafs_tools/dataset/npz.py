"""Reading a ``.npz`` archive of plain arrays safely: sizes checked before inflating.

``numpy.load`` allocates what a member's ``.npy`` header declares and inflates what the
zip stream holds, so a 37 MB archive can ask for gigabytes. :func:`read_npz` reads the
zip directory and every member's header first: each member named must be there, hold a
plain (non-object, so never pickled) array whose declared bytes fit in what the member
inflates to, and the total stays under ``max_bytes``. Only then is anything inflated, and
a member never yields more than its declared size. A truncated or corrupt archive is a
one-line :class:`~mafs_tools.errors.DatasetError` naming the file.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import DatasetError, MissingFileError

DEFAULT_MAX_NPZ_BYTES = 1 << 30
"""Largest total of the arrays :func:`read_npz` inflates, bytes (1 GiB)."""

_ARCHIVE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError)


def _header(member: IO[bytes]) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
    """(shape, fortran_order, dtype) of the ``.npy`` stream ``member``, header only."""
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(member)
    if version in ((2, 0), (3, 0)):
        return np.lib.format.read_array_header_2_0(member)
    raise ValueError(f"unsupported .npy format version {version}")


def _declared(path: Path, archive: zipfile.ZipFile, names: Sequence[str]) -> list[int]:
    """The bytes each member's header declares, checked against the member's own size."""
    members = {info.filename: info for info in archive.infolist()}
    sizes = []
    for name in names:
        info = members.get(f"{name}.npy")
        if info is None:
            raise DatasetError(f"{path}: no array {name!r} in the archive")
        with archive.open(info) as member:
            shape, _, dtype = _header(member)
            header = member.tell()
        if dtype.hasobject:
            raise DatasetError(f"{path}: array {name!r} holds Python objects; refused")
        nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
        if header + nbytes > info.file_size:
            raise DatasetError(
                f"{path}: array {name!r} declares {shape} {dtype} but its member holds "
                f"{info.file_size} bytes (truncated or corrupt)"
            )
        sizes.append(nbytes)
    return sizes


def read_npz(
    path: str | os.PathLike[str], names: Sequence[str], max_bytes: int = DEFAULT_MAX_NPZ_BYTES
) -> dict[str, NDArray[Any]]:
    """The arrays ``names`` of the ``.npz`` at ``path``, each checked before it is inflated
    (see the module); their total must be at most ``max_bytes``."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, ".npz archive")
    try:
        with zipfile.ZipFile(path) as archive:
            sizes = _declared(path, archive, names)
            if sum(sizes) > max_bytes:
                raise DatasetError(
                    f"{path}: its arrays declare {sum(sizes) / 2**20:.0f} MiB, over the "
                    f"{max_bytes / 2**20:.0f} MiB this reader inflates; refused"
                )
            arrays = {}
            for name in names:
                with archive.open(f"{name}.npy") as member:
                    arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
    except DatasetError:
        raise
    except (*_ARCHIVE_ERRORS, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable .npz archive ({exc})") from None
    return arrays
