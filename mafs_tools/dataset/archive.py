"""Zip archives read by mafs (torch checkpoints, ``.npz`` arrays), sized before inflating.

A zip record declares the size it inflates to; :func:`check_zip_sizes` reads only the
central directory and refuses an archive whose records would inflate past a budget, or
whose compressed records inflate more than :data:`MAX_RATIO` times (a zip bomb: 4 MB that
become 4 GB), before any reader allocates them.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from mafs_tools.errors import InputError

MAX_RATIO = 50
"""Largest inflation of one compressed record accepted (torch and ``np.savez`` store
tensors uncompressed; ``np.savez_compressed`` of float data reaches ~10x; 4 GB of zeros
deflated is 1,000x)."""
_SMALL = 1 << 20
"""Records under 1 MB are not judged by their ratio (a run of zeros compresses well)."""


def check_zip_sizes(
    path: str | os.PathLike[str], max_bytes: int, error: type[InputError] = InputError
) -> None:
    """Refuse (with ``error``, naming ``path``) a zip archive whose records declare more
    than ``max_bytes`` in all, or inflate more than :data:`MAX_RATIO` times. A file that
    is not a zip archive passes: its reader judges it (its size is its memory)."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        return
    try:
        with zipfile.ZipFile(path) as archive:
            records = archive.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise error(f"{path}: not a readable zip archive ({exc})") from None
    total = sum(record.file_size for record in records)
    if total > max_bytes:
        raise error(
            f"{path}: its records would inflate to {total / 2**20:,.0f} MiB, over the "
            f"{max_bytes / 2**20:,.0f} MiB allowed; not a file mafs reads"
        )
    for record in records:
        inflated = record.file_size
        if inflated > _SMALL and inflated > MAX_RATIO * max(record.compress_size, 1):
            raise error(
                f"{path}: record {record.filename} inflates {inflated / 2**20:,.0f} MiB from "
                f"{record.compress_size / 2**20:,.1f} MiB (a zip bomb?); not a file mafs reads"
            )
