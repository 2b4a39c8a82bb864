from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import mercantile
import numpy as np
import pytest
from tileserver import (
    TOP_LEFT,
    cut_tiles,
    expected_crop,
    inner_bbox,
    png_header_only,
    source_image,
)

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import decode_image
from mafs_tools.errors import InputError
from mafs_tools.geo import Bounds, MapGeoref, Tile
from mafs_tools.tiles.sources import (
    FolderSource,
    MBTilesSource,
    UrlTemplate,
    open_source,
    quadkey,
    tms_row,
    write_mbtiles,
)


def test_url_template_placeholders() -> None:
    tile = Tile(3, 5, 4)
    template = UrlTemplate("https://{s}.example.org/{z}/{x}/{y}.png?tms={-y}&q={q}", ("a", "b"))
    assert template.url(tile) == "https://a.example.org/4/3/5.png?tms=10&q=" + quadkey(tile)
    assert template.url(Tile(4, 5, 4)).startswith("https://b.")
    assert quadkey(tile) == mercantile.quadkey(3, 5, 4)
    assert quadkey(Tile(0, 0, 0)) == ""
    assert tms_row(tile) == 10
    with pytest.raises(InputError, match="unknown placeholder"):
        UrlTemplate("https://x.org/{z}/{x}/{row}.png")
    with pytest.raises(InputError, match="needs"):
        UrlTemplate("https://x.org/{z}/{x}.png")


def test_open_source_tells_the_kinds_apart(tmp_path: Path, tile_folder: Path) -> None:
    assert isinstance(open_source("https://t.example/{z}/{x}/{y}.png"), UrlTemplate)
    assert isinstance(open_source(str(tile_folder)), FolderSource)
    mbtiles = write_mbtiles(tmp_path / "t.mbtiles", {TOP_LEFT: b"x"})
    assert isinstance(open_source(str(mbtiles)), MBTilesSource)
    (tmp_path / "note.txt").write_text("hello")
    for bad in (tmp_path / "note.txt", tmp_path / "nowhere", tmp_path / "empty"):
        (tmp_path / "empty").mkdir(exist_ok=True)
        with pytest.raises(InputError):
            open_source(str(bad))
    fake = tmp_path / "fake.mbtiles"
    sqlite3.connect(fake).execute("CREATE TABLE other (a)").connection.commit()
    with pytest.raises(InputError, match="not an MBTiles"):
        open_source(str(fake))


def test_mbtiles_gives_the_same_map_as_its_folder(tmp_path: Path, tile_folder: Path) -> None:
    tiles = cut_tiles(source_image())
    mbtiles = write_mbtiles(tmp_path / "block.mbtiles", tiles)
    # Rows are stored TMS (from the south), as the MBTiles spec says.
    row = sqlite3.connect(mbtiles).execute("SELECT MIN(tile_row) FROM tiles").fetchone()[0]
    assert row == tms_row(Tile(TOP_LEFT.x, TOP_LEFT.y + 3, 19))
    bbox = inner_bbox()
    outs = {}
    for name, source in (("folder", tile_folder), ("mbtiles", mbtiles)):
        outs[name] = tmp_path / name
        args = ["tiles", "--bbox", bbox, "--source", str(source), "--out", str(outs[name])]
        assert main([*args, "--quiet"]) == 0
        assert main(["check", str(outs[name])]) == 0
    a, b = decode_image(outs["folder"] / "img.png"), decode_image(outs["mbtiles"] / "img.png")
    west, south, east, north = (float(v) for v in bbox.split(","))
    georef = MapGeoref.from_bounds_at_zoom(Bounds(west, south, east, north), 19)
    assert np.array_equal(a, b) and np.array_equal(a, expected_crop(source_image(), georef))
    assert json.loads((outs["mbtiles"] / "map.json").read_text())["image_source"].endswith(
        "block.mbtiles"
    )


# ----------------------------------------------------------------------------- hostile files
# issue 26: MB_hash (critical), MB_hash2, MB_q, MB_text, MB_null, MB_bomb, MB_view4, TF02


def _bbox_of(tile: Tile) -> str:
    from mafs_tools.geo import tile_bounds

    b = tile_bounds(tile)
    dx, dy = (b.east - b.west) / 8, (b.north - b.south) / 8
    return f"{b.west + dx},{b.south + dy},{b.east - dx},{b.north - dy}"


def _one_tile_map(tmp_path: Path, source: Path | str, *extra: str) -> int:
    return main(["tiles", "--bbox", _bbox_of(TOP_LEFT), "--zoom", str(TOP_LEFT.z), "--source",
                 str(source), "--out", str(tmp_path / "out" / "map"), "--quiet", *extra])  # fmt: skip


def _mbtiles_with(path: Path, data: object) -> Path:
    connection = sqlite3.connect(path)
    connection.execute("CREATE TABLE tiles (zoom_level, tile_column, tile_row, tile_data)")
    connection.execute(
        "INSERT INTO tiles VALUES (?, ?, ?, ?)", (TOP_LEFT.z, TOP_LEFT.x, tms_row(TOP_LEFT), data)
    )
    connection.commit()
    connection.close()
    return path


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _good_mbtiles(path: Path) -> Path:
    return write_mbtiles(path, cut_tiles(source_image()))


@pytest.mark.parametrize(
    "name", ["a#b.mbtiles", "c?mode=rwc.mbtiles", "d%23e.mbtiles", "f&immutable=0.mbtiles"]
)
def test_an_mbtiles_file_is_read_whatever_its_name(tmp_path: Path, name: str) -> None:
    # MB_hash (critical), MB_q: the name is quoted into the SQLite URI, never parsed as one.
    folder = tmp_path / "in"
    folder.mkdir()
    source = _good_mbtiles(folder / name)
    before = _snapshot(folder)
    assert _one_tile_map(tmp_path, source) == 0
    assert _snapshot(folder) == before  # nothing created, nothing changed beside the input
    image = decode_image(tmp_path / "out" / "map" / "img.png")
    assert image.shape[0] > 100 and image.std() > 10  # the tiles were read


def test_the_file_named_is_read_never_a_file_its_name_starts_with(tmp_path: Path, capsys) -> None:
    # MB_hash2: 'b#x.mbtiles' has no tiles; 'b' beside it is a good MBTiles file.
    folder = tmp_path / "in"
    folder.mkdir()
    _good_mbtiles(folder / "b")
    sqlite3.connect(folder / "b#x.mbtiles").execute("CREATE TABLE foo (a)").connection.commit()
    before = _snapshot(folder)
    assert _one_tile_map(tmp_path, folder / "b#x.mbtiles") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "b#x.mbtiles: not an MBTiles file" in err, err
    assert _snapshot(folder) == before


def _make_view(path: Path, sql: list[str]) -> Path:
    connection = sqlite3.connect(path)
    for statement in sql:
        connection.execute(statement)
    connection.commit()
    connection.close()
    return path


RECURSIVE_VIEW = (
    "CREATE VIEW tiles AS WITH RECURSIVE r(n) AS (SELECT 0 UNION ALL SELECT n+1 FROM r) "
    "SELECT 19 AS zoom_level, n/100000000000 AS tile_column, n/100000000001 AS tile_row, "
    "randomblob(16) AS tile_data FROM r"
)

# MBTiles files whose schema is refused up front (FormatError naming the file), quickly
BAD_SCHEMAS = [
    pytest.param([RECURSIVE_VIEW], "a view without the standard map/images", id="MB_view4-recursive-view"),
    pytest.param(["CREATE TABLE map (zoom_level, tile_column, tile_row, tile_id)", RECURSIVE_VIEW],
                 "a view without the standard map/images", id="view-with-map-only"),
    pytest.param(["CREATE VIRTUAL TABLE tiles USING fts5(zoom_level, tile_column, tile_row, tile_data)"],
                 "not a table", id="virtual-table"),
    pytest.param(["CREATE TABLE tiles (z, x, y, data)"], "not a table", id="wrong-columns"),
    pytest.param(["CREATE TABLE other (a)"], "missing", id="no-tiles"),
]  # fmt: skip


@pytest.mark.parametrize(("sql", "needle"), BAD_SCHEMAS)
def test_only_a_real_tiles_table_or_the_standard_view_schema_is_read(
    tmp_path: Path, capsys, sql: list[str], needle: str
) -> None:
    source = _make_view(tmp_path / "bad.mbtiles", sql)
    assert _one_tile_map(tmp_path, source) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.mbtiles: not an MBTiles file" in err, err
    assert needle in err, err


def test_the_standard_map_images_schema_is_read_through_its_tables(tmp_path: Path) -> None:
    tiles = cut_tiles(source_image())
    source = _make_view(
        tmp_path / "view.mbtiles",
        [
            "CREATE TABLE map (zoom_level, tile_column, tile_row, tile_id)",
            "CREATE TABLE images (tile_data BLOB, tile_id TEXT)",
            "CREATE VIEW tiles AS SELECT map.zoom_level AS zoom_level, map.tile_column AS "
            "tile_column, map.tile_row AS tile_row, images.tile_data AS tile_data FROM map "
            "JOIN images ON images.tile_id = map.tile_id",
        ],
    )
    connection = sqlite3.connect(source)
    for i, (tile, data) in enumerate(tiles.items()):
        connection.execute(
            "INSERT INTO map VALUES (?, ?, ?, ?)", (tile.z, tile.x, tms_row(tile), str(i))
        )
        connection.execute("INSERT INTO images VALUES (?, ?)", (data, str(i)))
    connection.commit()
    connection.close()
    via_view = MBTilesSource(source)
    assert via_view.read(TOP_LEFT) == tiles[TOP_LEFT]
    assert via_view.read(Tile(0, 0, 0)) is None


def test_a_query_past_its_deadline_is_a_one_line_error(tmp_path: Path) -> None:
    # A real tiles table without an index: every lookup scans it; the deadline stops it.
    source = tmp_path / "slow.mbtiles"
    connection = sqlite3.connect(source)
    connection.execute("CREATE TABLE tiles (zoom_level, tile_column, tile_row, tile_data)")
    connection.executemany(
        "INSERT INTO tiles VALUES (?, ?, ?, ?)", ((5, i, i, b"x") for i in range(300_000))
    )
    connection.commit()
    connection.close()
    mbtiles = MBTilesSource(source, query_timeout_s=1e-6)
    with pytest.raises(InputError, match=r"slow\.mbtiles: a query ran over .* an index"):
        mbtiles.read(TOP_LEFT)


# tile_data that is no tile: a per-tile reason, exit 2 naming the tile (or filled with --allow-missing)
BAD_TILE_DATA = [
    pytest.param("not an image", "tile_data is TEXT, not an image BLOB", id="MB_text"),
    pytest.param(None, "tile_data is NULL, not an image BLOB", id="MB_null"),
    pytest.param(12345, "tile_data is INTEGER, not an image BLOB", id="integer"),
    pytest.param(png_header_only(20000, 20000), "is a 20000x20000 PNG image, not a 256x256 tile", id="MB_bomb"),
    pytest.param(b"\x89PNG\r\n\x1a\n" + bytes(9 * 1024 * 1024), "9,437,192 bytes, over the 8,388,608-byte cap",
                 id="over-cap"),
    pytest.param(b"<html>rate limited</html>", "is not a PNG, JPEG or WebP image", id="html"),
]  # fmt: skip


@pytest.mark.parametrize(("data", "needle"), BAD_TILE_DATA)
def test_tile_data_that_is_no_tile_is_a_per_tile_error(
    tmp_path: Path, capsys, data: object, needle: str
) -> None:
    source = _mbtiles_with(tmp_path / "t.mbtiles", data)
    assert _one_tile_map(tmp_path, source) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unexpected" not in err, err
    assert f"{TOP_LEFT.z}/{TOP_LEFT.x}/{TOP_LEFT.y} (" in err and needle in err, err


def _sparse(path: Path, size: int) -> Path:
    with path.open("wb") as handle:
        handle.truncate(size)
    return path


def test_a_tile_file_over_the_cap_is_never_read(tmp_path: Path, tile_folder: Path) -> None:
    # TF02: tiles that are links to a 3 GB (sparse) file, and a 9 MB regular file.
    huge = _sparse(tmp_path / "huge.bin", 3 * 1024**3)
    first = tile_folder / str(TOP_LEFT.z) / str(TOP_LEFT.x) / f"{TOP_LEFT.y}.png"
    first.unlink()
    first.symlink_to(huge)
    second = Tile(TOP_LEFT.x + 1, TOP_LEFT.y, TOP_LEFT.z)
    big = tile_folder / str(second.z) / str(second.x) / f"{second.y}.png"
    _sparse(big, 9 * 1024 * 1024)
    with pytest.raises(
        InputError, match=r"a link to .*huge\.bin\) is 3,221,225,472 bytes, over the"
    ):
        FolderSource(tile_folder).read(TOP_LEFT)
    out = tmp_path / "out" / "map"
    bbox = inner_bbox()
    args = ["tiles", "--bbox", bbox, "--source", str(tile_folder), "--out", str(out), "--quiet"]
    assert main([*args, "--allow-missing"]) == 0
    missing = json.loads((out / "map.json").read_text())["missing_tiles"]
    assert missing == [f"19/{TOP_LEFT.x}/{TOP_LEFT.y}", f"19/{second.x}/{second.y}"]
