"""Resource limits: estimate what a job needs before allocating it, and refuse early.

Commands that can be asked for more than the machine has (``localize --particles``,
``osm --zoom/--bbox``, ``simulate --length``) estimate their memory (and disk) first and
refuse with one line naming the estimate, the limit and how to raise it. The memory limit
is ``--max-memory`` (``8G``, ``512M``, ``1.5GiB``), by default 80 % of the RAM available
when the command starts.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from mafs_tools.errors import InputError


class ResourceLimitError(InputError):
    """A job would need more memory or disk than allowed. CLI exit code 2."""


_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40, "p": 1 << 50}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgtp]?)(?:i?b)?\s*$", re.IGNORECASE)


def parse_size(text: str) -> int:
    """Bytes of a size like ``8G``, ``512M``, ``1.5GiB`` or ``1000000`` (powers of 1024)."""
    match = _SIZE.match(text)
    if not match:
        raise ValueError(f"expected a size like 8G, 512M or 1.5GiB, got {text!r}")
    return int(float(match.group(1)) * _UNITS[match.group(2).lower()])


def format_size(size: float) -> str:
    """``1.5 GiB``-style text of a byte count."""
    if abs(size) < 1024:
        return f"{size:.0f} B"
    value = float(size)
    for unit in ("KiB", "MiB", "GiB", "TiB"):
        value /= 1024
        if abs(value) < 1024:
            return f"{value:.1f} {unit}"
    return f"{value / 1024:.1f} PiB"


def available_memory() -> int:
    """Bytes of RAM available now (``MemAvailable`` of /proc/meminfo, else free pages)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def default_memory_limit() -> int:
    """80 % of the available RAM: the default of ``--max-memory``."""
    return int(available_memory() * 0.8)


def check_memory(estimate: float, limit: int | None, what: str) -> None:
    """Refuse when ``what`` needs an estimated ``estimate`` bytes over ``limit``
    (None: :func:`default_memory_limit`)."""
    limit = default_memory_limit() if limit is None else limit
    if estimate > limit:
        raise ResourceLimitError(
            f"{what} needs about {format_size(estimate)} of memory, over the limit of "
            f"{format_size(limit)}; ask for less, or raise the limit with --max-memory SIZE "
            "(default: 80% of the available RAM)"
        )


def check_disk(estimate: float, folder: str | os.PathLike[str], what: str) -> None:
    """Refuse when ``what`` would write an estimated ``estimate`` bytes into ``folder``
    (or its nearest existing parent) and the file system has less free."""
    path = Path(os.path.abspath(folder))
    while not path.exists() and path != path.parent:
        path = path.parent
    free = shutil.disk_usage(path).free
    if estimate > free:
        raise ResourceLimitError(
            f"{folder}: {what} would write about {format_size(estimate)}, but only "
            f"{format_size(free)} is free there; ask for less or free some space"
        )
