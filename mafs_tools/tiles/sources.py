"""Where XYZ tiles come from: a URL template, a folder of tiles or an MBTiles file.

Every source answers ``read(tile) -> bytes | None`` (``None``: the source has no such tile;
a :class:`~mafs_tools.errors.TileError` when the tile it holds cannot be used, e.g. a file
over :data:`~mafs_tools.tiles.tileimage.MAX_TILE_BYTES`). Remote sources
(:class:`UrlTemplate`) are fetched through :mod:`mafs_tools.tiles.download`, which caches
them in a :class:`FolderSource`-layout directory; local sources are read directly.

A URL may carry credentials (``user:password@``) or an API key (its query): only
:func:`public_url` of it is ever written or printed.
"""

from __future__ import annotations

import contextlib
import os
import re
import sqlite3
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol
from urllib.parse import quote, urlsplit

from mafs_tools.errors import FormatError, InputError, TileError
from mafs_tools.geo import Tile
from mafs_tools.tiles.tileimage import MAX_TILE_BYTES

TILE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_KNOWN_PLACEHOLDERS = {"z", "x", "y", "-y", "s", "q", "r"}
_SUBDOMAIN = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?$")
_CONTROL_OR_SPACE = re.compile(r"[\x00-\x20\x7f]")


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


def public_url(url: str) -> str:
    """``url`` without its credentials (``user:password@``), query and fragment: what may
    be written or printed. Works on any string (also one that does not parse as a URL)."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        return re.split(r"[?#]", url, maxsplit=1)[0]
    ends = [i for i in (rest.find("/"), rest.find("?"), rest.find("#")) if i >= 0]
    authority_end = min(ends, default=len(rest))
    host = rest[:authority_end].rpartition("@")[2]
    path = re.split(r"[?#]", rest[authority_end:], maxsplit=1)[0]
    return f"{scheme}://{host}{path}"


def parse_subdomains(text: str) -> tuple[str, ...]:
    """``--subdomains``: ``abc`` (one letter each, as Leaflet writes them) or
    ``t0,t1,t2``; each a host name label. A ValueError says what is wrong."""
    names = (
        tuple(n for n in (p.strip() for p in text.split(",")) if n)
        if "," in text
        else tuple(text.strip())
    )
    bad = [n for n in names if not _SUBDOMAIN.match(n)]
    if not names or bad:
        raise ValueError(
            f"{text!r}: give subdomains as letters (abc) or a comma list (t0,t1), each a host "
            "name label of letters, digits and -"
        )
    return names


@dataclass(frozen=True)
class UrlTemplate:
    """An XYZ URL template: ``{z}``, ``{x}``, ``{y}``, ``{-y}`` (TMS row), ``{q}`` (quadkey),
    ``{s}`` (one of ``subdomains``, chosen from the tile so a tile keeps its host) and
    ``{r}`` (``scale_suffix``: ``@2x`` for high-resolution tiles, as in Leaflet templates).

    Checked up front: http(s), a host, a port in 1..65535, no spaces or control characters,
    a URL that every subdomain turns into a valid request.
    """

    template: str
    subdomains: tuple[str, ...] = ("a", "b", "c")
    scale_suffix: str = "@2x"

    @property
    def cache_key(self) -> str:
        """What identifies the tiles it serves: the template with ``{r}`` filled in."""
        return self.template.replace("{r}", self.scale_suffix)

    def __post_init__(self) -> None:
        self._check_placeholders()
        for subdomain in self.subdomains or ("",):
            self._check_url(self._fill(Tile(1, 1, 1), subdomain))

    def _error(self, problem: str) -> InputError:
        return InputError(f"--source {public_url(self.template)!r}: {problem}")

    def _check_placeholders(self) -> None:
        if not self.template.startswith(("http://", "https://")):
            raise self._error("a URL template must start with http(s)://")
        names = set(_PLACEHOLDER.findall(self.template))
        unknown = names - _KNOWN_PLACEHOLDERS
        if unknown:
            raise self._error(
                f"unknown placeholder(s) {', '.join('{' + n + '}' for n in sorted(unknown))}; "
                "use {z} {x} {y} {-y} {q} {s} {r}"
            )
        if "q" not in names and not ({"z", "x"} <= names and names & {"y", "-y"}):
            raise self._error("a URL template needs {z}, {x} and {y} (or {-y}), or {q}")
        if "s" in names and not self.subdomains:
            raise self._error("{s} needs at least one subdomain")

    def _check_url(self, url: str) -> None:
        import requests

        if _CONTROL_OR_SPACE.search(url):
            raise self._error("a URL must not hold spaces or control characters")
        try:
            parts = urlsplit(url)
            port = parts.port
        except ValueError:
            raise self._error(
                "the host or port does not parse (a port is 1..65535; an IPv6 host goes in [])"
            ) from None
        if not parts.hostname:
            raise self._error("the URL has no host")
        if port == 0:
            raise self._error("port 0 is not a port to connect to")
        try:
            requests.Request("GET", url).prepare()
        except (requests.RequestException, ValueError) as exc:
            raise self._error(f"not a valid URL ({type(exc).__name__})") from None

    def _fill(self, tile: Tile, subdomain: str) -> str:
        values = {
            "z": str(tile.z),
            "x": str(tile.x),
            "y": str(tile.y),
            "-y": str(tms_row(tile)),
            "q": quadkey(tile),
            "s": subdomain,
            "r": self.scale_suffix,
        }
        return _PLACEHOLDER.sub(lambda m: values[m.group(1)], self.template)

    def url(self, tile: Tile) -> str:
        subdomains = self.subdomains
        return self._fill(
            tile, subdomains[(tile.x + tile.y) % len(subdomains)] if subdomains else ""
        )

    def describe(self) -> str:
        """The template as it may be shown (no credentials, no query)."""
        return public_url(self.template)


def read_capped(path: Path, cap: int = MAX_TILE_BYTES) -> bytes:
    """The bytes of a file of at most ``cap`` bytes, else a TileError (the size is checked
    before reading, so a link to a huge file costs nothing)."""
    with path.open("rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        data = handle.read(cap + 1) if size <= cap else b""
    if size > cap or len(data) > cap:
        name = f"{path} (a link to {os.path.realpath(path)})" if path.is_symlink() else str(path)
        raise TileError(f"{name} is {max(size, len(data)):,} bytes, over the {cap:,}-byte cap")
    return data


@dataclass(frozen=True)
class FolderSource:
    """A folder of tiles laid out ``Z/X/Y.<ext>`` (ext one of :data:`TILE_SUFFIXES`).

    ``tms=True`` reads rows counted from the south (``Z/X/{-y}.<ext>``). A tile file (or
    what a link points to) over :data:`MAX_TILE_BYTES` is a TileError, never read.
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
        return read_capped(path) if path is not None else None

    def describe(self) -> str:
        return str(self.root)


def sqlite_readonly_uri(path: Path) -> str:
    """A SQLite URI that opens ``path`` read-only, whatever characters its name holds
    (``#``, ``?`` and ``%`` are escaped, so no part of the name is read as a URI query or
    fragment). ``immutable=1`` (no locks, no ``-wal``/``-shm`` files created) unless a
    write-ahead log beside it still holds changes."""
    absolute = os.path.abspath(path)
    wal = Path(absolute + "-wal")
    immutable = not (wal.exists() and wal.stat().st_size > 0)
    return f"file:{quote(absolute)}?mode=ro" + ("&immutable=1" if immutable else "")


class MBTilesSource:
    """An MBTiles file (SQLite; ``tiles(zoom_level, tile_column, tile_row, tile_data)`` with
    TMS rows counted from the south). Thread-safe for reading.

    Opened read-only by a quoted URI (:func:`sqlite_readonly_uri`). Only a real ``tiles``
    table is read, or, when ``tiles`` is a view, the standard ``map`` and ``images`` tables
    behind it (queried directly, never the view). Every query runs under a deadline of
    ``query_timeout_s`` (a SQLite progress handler), so no file can make one run forever;
    a ``tile_data`` that is not a BLOB of at most :data:`MAX_TILE_BYTES` is a TileError.
    """

    def __init__(self, path: Path, query_timeout_s: float = 10.0) -> None:
        self.path = path
        self.query_timeout_s = query_timeout_s
        self._uri = sqlite_readonly_uri(path)
        with self._connection() as connection:
            self._query = self._tile_query(connection)

    @contextlib.contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        """A read-only connection whose queries stop at the deadline (FormatError)."""
        try:
            connection = sqlite3.connect(self._uri, uri=True)
        except sqlite3.Error as exc:
            raise FormatError(f"{self.path}: cannot be opened as SQLite ({exc})") from None
        deadline = time.monotonic() + self.query_timeout_s
        connection.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
        try:
            yield connection
        except sqlite3.OperationalError as exc:
            if "interrupt" not in str(exc):
                raise FormatError(f"{self.path}: not a readable MBTiles file ({exc})") from None
            raise FormatError(
                f"{self.path}: a query ran over {self.query_timeout_s:g} s; an MBTiles file "
                "needs an index on tiles(zoom_level, tile_column, tile_row)"
            ) from None
        except sqlite3.DatabaseError as exc:
            raise FormatError(f"{self.path}: not a readable MBTiles file ({exc})") from None
        finally:
            connection.close()

    def _tile_query(self, connection: sqlite3.Connection) -> str:
        """The query of one tile's data: from the ``tiles`` table, or from the ``map`` and
        ``images`` tables of the standard view schema; a FormatError for anything else."""
        kinds = {
            name: (kind, (sql or "").lstrip().upper().startswith("CREATE VIRTUAL"))
            for name, kind, sql in connection.execute(
                "SELECT lower(name), type, sql FROM sqlite_master "
                "WHERE lower(name) IN ('tiles', 'map', 'images')"
            )
        }

        def table_with(name: str, columns: set[str]) -> bool:
            if kinds.get(name) != ("table", False):
                return False
            found = {row[1].lower() for row in connection.execute(f"PRAGMA table_info({name})")}
            return columns <= found

        if table_with("tiles", {"zoom_level", "tile_column", "tile_row", "tile_data"}):
            return _TILE_SQL.format(data="tile_data", source="tiles", where="")
        view = kinds.get("tiles", ("",))[0] == "view"
        if (
            view
            and table_with("map", {"zoom_level", "tile_column", "tile_row", "tile_id"})
            and table_with("images", {"tile_id", "tile_data"})
        ):
            return _TILE_SQL.format(
                data="images.tile_data",
                source="map JOIN images ON images.tile_id = map.tile_id",
                where="map.",
            )
        what = "a view without the standard map/images tables" if view else "not a table"
        if "tiles" not in kinds:
            what = "missing"
        raise FormatError(
            f"{self.path}: not an MBTiles file: its tiles table is {what} (a tiles table of "
            "zoom_level, tile_column, tile_row, tile_data, or the standard map/images "
            "schema, is needed)"
        )

    def read(self, tile: Tile) -> bytes | None:
        """The tile's bytes, ``None`` if the file has no such tile, a TileError if its
        ``tile_data`` is not a BLOB of at most :data:`MAX_TILE_BYTES`."""
        with self._connection() as connection:
            row = connection.execute(
                self._query, (MAX_TILE_BYTES, tile.z, tile.x, tms_row(tile))
            ).fetchone()
        if row is None:
            return None
        kind, length, data = row
        if kind != "blob":
            raise TileError(f"tile_data is {kind.upper()}, not an image BLOB")
        if data is None:
            raise TileError(f"tile_data is {length:,} bytes, over the {MAX_TILE_BYTES:,}-byte cap")
        return bytes(data)

    def describe(self) -> str:
        return str(self.path)


_TILE_SQL = (
    "SELECT typeof({data}), length({data}), "
    "CASE WHEN typeof({data}) = 'blob' AND length({data}) <= ? THEN {data} END "
    "FROM {source} WHERE {where}zoom_level = ? AND {where}tile_column = ? "
    "AND {where}tile_row = ? LIMIT 1"
)


def write_mbtiles(
    path: Path, tiles: dict[Tile, bytes], name: str = "mafs", fmt: str = "png"
) -> Path:
    """Write tiles into a new MBTiles file (atomically: a new temporary file beside it,
    renamed at the end)."""
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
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
    except BaseException:
        connection.close()
        tmp.unlink(missing_ok=True)
        raise
    connection.close()
    tmp.replace(path)
    return path


def open_source(
    spec: str, subdomains: tuple[str, ...] = ("a", "b", "c"), scale_suffix: str = "@2x"
) -> UrlTemplate | FolderSource | MBTilesSource:
    """Parse ``--source``: a URL template (with its ``{s}`` and ``{r}`` values), a tile
    folder (``Z/X/Y.png``) or an ``.mbtiles`` file."""
    if spec.startswith(("http://", "https://")):
        return UrlTemplate(spec, subdomains, scale_suffix)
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
        f"--source {public_url(spec)!r}: neither a URL template (http(s)://...{{z}}/{{x}}/{{y}}), "
        "a folder of tiles nor an MBTiles file"
    )
