"""Where XYZ tiles come from: a URL template, a folder of tiles or an MBTiles file.

Every source answers ``read(tile) -> bytes | None`` (``None``: the source has no such tile).
Remote sources (:class:`UrlTemplate`) are fetched through :mod:`mafs_tools.tiles.download`,
which caches them in a :class:`FolderSource`-layout directory; local sources are read
directly.
"""

from __future__ import annotations

import re
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from mafs_tools.errors import FormatError, InputError
from mafs_tools.geo import Tile

TILE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_KNOWN_PLACEHOLDERS = {"z", "x", "y", "-y", "s", "q"}


class TileSource(Protocol):
    """Anything that returns the encoded bytes of a tile, or ``None`` when it has none."""

    def read(self, tile: Tile) -> bytes | None: ...

    def describe(self) -> str: ...


def quadkey(tile: Tile) -> str:
    """The Bing-style quadkey of a tile (``""`` at zoom 0)."""
    digits = []
    for level in range(tile.z, 0, -1):
        mask = 1 << (level - 1)
        digit = (1 if tile.x & mask else 0) + (2 if tile.y & mask else 0)
        digits.append(str(digit))
    return "".join(digits)


def tms_row(tile: Tile) -> int:
    """The TMS row (counted from the south) of an XYZ tile."""
    return (1 << tile.z) - 1 - tile.y


@dataclass(frozen=True)
class UrlTemplate:
    """An XYZ URL template: ``{z}``, ``{x}``, ``{y}``, ``{-y}`` (TMS row), ``{q}`` (quadkey)
    and ``{s}`` (one of ``subdomains``, chosen from the tile so a tile keeps its host)."""

    template: str
    subdomains: tuple[str, ...] = ("a", "b", "c")

    def __post_init__(self) -> None:
        if not self.template.startswith(("http://", "https://")):
            raise InputError(
                f"--source {self.template!r}: a URL template must start with http(s)://"
            )
        names = set(_PLACEHOLDER.findall(self.template))
        unknown = names - _KNOWN_PLACEHOLDERS
        if unknown:
            raise InputError(
                f"--source {self.template!r}: unknown placeholder(s) "
                f"{', '.join('{' + n + '}' for n in sorted(unknown))}; use {{z}} {{x}} {{y}} "
                "{-y} {q} {s}"
            )
        if "q" not in names and not ({"z", "x"} <= names and names & {"y", "-y"}):
            raise InputError(
                f"--source {self.template!r}: a URL template needs {{z}}, {{x}} and {{y}} "
                "(or {-y}), or {q}"
            )
        if "s" in names and not self.subdomains:
            raise InputError(f"--source {self.template!r}: {{s}} needs at least one subdomain")

    def url(self, tile: Tile) -> str:
        values = {
            "z": str(tile.z),
            "x": str(tile.x),
            "y": str(tile.y),
            "-y": str(tms_row(tile)),
            "q": quadkey(tile),
            "s": self.subdomains[(tile.x + tile.y) % len(self.subdomains)]
            if self.subdomains
            else "",
        }
        return _PLACEHOLDER.sub(lambda m: values[m.group(1)], self.template)

    def describe(self) -> str:
        return self.template


@dataclass(frozen=True)
class FolderSource:
    """A folder of tiles laid out ``Z/X/Y.<ext>`` (ext one of :data:`TILE_SUFFIXES`).

    ``tms=True`` reads rows counted from the south (``Z/X/{-y}.<ext>``).
    """

    root: Path
    tms: bool = False

    def path_of(self, tile: Tile) -> Path | None:
        row = tms_row(tile) if self.tms else tile.y
        folder = self.root / str(tile.z) / str(tile.x)
        for suffix in TILE_SUFFIXES:
            candidate = folder / f"{row}{suffix}"
            if candidate.is_file():
                return candidate
        return None

    def read(self, tile: Tile) -> bytes | None:
        path = self.path_of(tile)
        return path.read_bytes() if path is not None else None

    def describe(self) -> str:
        return str(self.root)


class MBTilesSource:
    """An MBTiles file (SQLite; ``tiles(zoom_level, tile_column, tile_row, tile_data)`` with
    TMS rows counted from the south). Opened read-only; thread-safe for reading."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            connection.execute(
                "SELECT zoom_level, tile_column, tile_row, tile_data FROM tiles LIMIT 1"
            )
            connection.close()
        except sqlite3.DatabaseError as exc:
            raise FormatError(f"{path}: not an MBTiles file ({exc})") from None

    def read(self, tile: Tile) -> bytes | None:
        connection = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        try:
            row = connection.execute(
                "SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                (tile.z, tile.x, tms_row(tile)),
            ).fetchone()
        finally:
            connection.close()
        return bytes(row[0]) if row is not None else None

    def describe(self) -> str:
        return str(self.path)


def write_mbtiles(
    path: Path, tiles: dict[Tile, bytes], name: str = "mafs", fmt: str = "png"
) -> Path:
    """Write tiles into a new MBTiles file (atomically: a temporary file renamed at the end)."""
    tmp = path.with_name(f".{path.name}.part")
    tmp.unlink(missing_ok=True)
    connection = sqlite3.connect(tmp)
    try:
        connection.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
        connection.execute(
            "CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, "
            "tile_data BLOB)"
        )
        connection.execute(
            "CREATE UNIQUE INDEX tile_index ON tiles (zoom_level, tile_column, tile_row)"
        )
        connection.executemany(
            "INSERT INTO metadata VALUES (?, ?)", [("name", name), ("format", fmt)]
        )
        connection.executemany(
            "INSERT INTO tiles VALUES (?, ?, ?, ?)",
            [(t.z, t.x, tms_row(t), sqlite3.Binary(data)) for t, data in tiles.items()],
        )
        connection.commit()
    finally:
        connection.close()
    tmp.replace(path)
    return path


def open_source(spec: str) -> UrlTemplate | FolderSource | MBTilesSource:
    """Parse ``--source``: a URL template, a tile folder (``Z/X/Y.png``) or an ``.mbtiles`` file."""
    if spec.startswith(("http://", "https://")):
        return UrlTemplate(spec)
    path = Path(spec)
    if path.is_dir():
        zooms = [p for p in path.iterdir() if p.is_dir() and p.name.isdigit()]
        if not zooms:
            raise InputError(
                f"--source {spec}: a tile folder must hold Z/X/Y.png (no zoom folders found)"
            )
        return FolderSource(path)
    if path.is_file():
        with path.open("rb") as handle:
            magic = handle.read(16)
        if magic.startswith(b"SQLite format 3"):
            return MBTilesSource(path)
        raise InputError(f"--source {spec}: a file source must be an MBTiles (SQLite) file")
    raise InputError(
        f"--source {spec!r}: neither a URL template (http(s)://...{{z}}/{{x}}/{{y}}), "
        "a folder of tiles nor an MBTiles file"
    )
