from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import mercantile
import numpy as np
import pytest
from tileserver import TOP_LEFT, cut_tiles, expected_crop, inner_bbox, source_image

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
