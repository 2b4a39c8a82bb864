"""Tiles of 512 px (``@2x``, Mapbox-style) and of 256 px, from a loopback server, a folder and
an MBTiles file: the size is read from the tiles (or given by ``--tile-size``) and the map
keeps their native resolution; ``--subdomains`` fills ``{s}`` (issue 21 item 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tileserver import TOP_LEFT, cut_tiles, encode, expected_crop, inner_bbox, serve, source_image

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import decode_image
from mafs_tools.geo import Bounds, MapGeoref, Tile, mercator_resolution
from mafs_tools.tiles.sources import write_mbtiles

TOP_LEFT_18 = Tile(TOP_LEFT.x // 2, TOP_LEFT.y // 2, 18)
"""The 512-px tile at zoom 18 holding the 256-px block's north-west tile (same ground)."""
IMAGE = source_image(size=2 * 512)
"""2 x 2 tiles of 512 px from TOP_LEFT_18: the ground of 4 x 4 tiles of 256 px at zoom 19."""


def _bbox() -> str:
    return inner_bbox(margin_px=40.0, size_px=600.0)


def _grid(zoom: int) -> MapGeoref:
    west, south, east, north = (float(v) for v in _bbox().split(","))
    return MapGeoref.from_bounds_at_zoom(Bounds(west, south, east, north), zoom)


def _folder(root: Path, tiles: dict[Tile, bytes], suffix: str = ".png") -> Path:
    for tile, data in tiles.items():
        path = root / str(tile.z) / str(tile.x) / f"{tile.y}{suffix}"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


def _tiles(tmp_path: Path, source: str, zoom: int, *extra: str) -> int:
    args = ["tiles", "--bbox", _bbox(), "--zoom", str(zoom), "--source", source, "--out",
            str(tmp_path / "map"), "--cache", str(tmp_path / "cache"), "--quiet",
            "--backoff", "0.01", *extra]  # fmt: skip
    return main(args)


def _assert_native_512_map(tmp_path: Path) -> None:
    """The map holds the 512-px tiles' pixels at zoom 18 + 1, one for one."""
    grid = _grid(19)
    image = decode_image(tmp_path / "map" / "img.png")
    assert np.array_equal(image, expected_crop(IMAGE, grid, TOP_LEFT_18, 512))
    info = json.loads((tmp_path / "map" / "map.json").read_text())
    assert (info["width"], info["height"], info["zoom"]) == (grid.width, grid.height, 19)
    assert (info["tile_zoom"], info["tile_size"]) == (18, 512)
    mpp = mercator_resolution(19) * np.cos(np.radians(grid.bounds.center[1]))
    assert info["meters_per_pixel"] == pytest.approx(mpp, rel=1e-3)
    assert main(["check", str(tmp_path / "map")]) == 0


# How the 512-px tiles are served: URL path, template, options
SERVED_512 = [
    pytest.param("/{z}/{x}/{y}@2x.png", [], id="at2x-url-detected"),
    pytest.param("/{z}/{x}/{y}{r}.png", [], id="leaflet-r-placeholder"),
    pytest.param("/{z}/{x}/{y}@2x.png", ["--tile-size", "512"], id="at2x-url-given"),
    pytest.param("/{z}/{x}/{y}.png", [], id="plain-url-detected"),
]


@pytest.mark.parametrize(("path", "options"), SERVED_512)
def test_512_px_tiles_from_a_server_keep_their_resolution(
    tmp_path: Path, path: str, options: list[str]
) -> None:
    with serve(cut_tiles(IMAGE, TOP_LEFT_18, 512)) as server:
        template = f"http://127.0.0.1:{server.port}{path}"
        assert _tiles(tmp_path, template, 18, *options) == 0
        asked = sorted({p for _, p, _, _ in server.log})
    _assert_native_512_map(tmp_path)
    suffix = "@2x.png" if "@2x" in path or "{r}" in path else ".png"
    assert all(p.endswith(suffix) for p in asked) and len(asked) == 4  # 2 x 2 tiles of 512


@pytest.mark.parametrize("kind", ["folder", "mbtiles"])
def test_512_px_tiles_from_a_folder_or_mbtiles(tmp_path: Path, kind: str) -> None:
    tiles = cut_tiles(IMAGE, TOP_LEFT_18, 512)
    folder = kind == "folder"
    source = (
        _folder(tmp_path / "tiles", tiles)
        if folder
        else write_mbtiles(tmp_path / "t.mbtiles", tiles)
    )
    assert _tiles(tmp_path, str(source), 18) == 0
    _assert_native_512_map(tmp_path)


def test_256_px_tiles_are_still_detected_as_256(tmp_path: Path, tile_folder: Path) -> None:
    assert _tiles(tmp_path, str(tile_folder), 19) == 0
    image = decode_image(tmp_path / "map" / "img.png")
    assert np.array_equal(image, expected_crop(source_image(), _grid(19)))
    info = json.loads((tmp_path / "map" / "map.json").read_text())
    assert (info["zoom"], info["tile_zoom"], info["tile_size"]) == (19, 19, 256)


def test_a_tile_size_that_does_not_match_the_tiles_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with serve(cut_tiles(IMAGE, TOP_LEFT_18, 512)) as server:
        template = f"http://127.0.0.1:{server.port}/{{z}}/{{x}}/{{y}}.png"
        assert _tiles(tmp_path, template, 18, "--tile-size", "256", "--retries", "1") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "is a 512x512 PNG image, not a 256x256 tile" in err, err


def test_a_tile_of_another_size_among_512_px_tiles_is_listed_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiles = cut_tiles(IMAGE, TOP_LEFT_18, 512)
    odd = Tile(TOP_LEFT_18.x + 1, TOP_LEFT_18.y + 1, 18)
    tiles[odd] = encode(np.zeros((256, 256, 3), np.uint8))
    source = _folder(tmp_path / "tiles", tiles)
    assert _tiles(tmp_path, str(source), 18) == 2
    err = capsys.readouterr().err.strip()
    assert f"18/{odd.x}/{odd.y} (is a 256x256 PNG image, not a 512x512 tile)" in err, err
    assert _tiles(tmp_path, str(source), 18, "--allow-missing") == 0
    info = json.loads((tmp_path / "map" / "map.json").read_text())
    assert info["missing_tiles"] == [f"18/{odd.x}/{odd.y}"] and info["tile_size"] == 512


@pytest.mark.parametrize(
    ("option", "expected"), [("xy", ["x", "y"]), ("t0,t1,t2", ["t0", "t1", "t2"])]
)
def test_subdomains_fill_s_and_each_tile_keeps_its_own(
    tmp_path: Path, option: str, expected: list[str]
) -> None:
    with serve(cut_tiles(source_image())) as server:
        template = f"http://127.0.0.1:{server.port}/{{s}}/{{z}}/{{x}}/{{y}}.png"
        assert _tiles(tmp_path, template, 19, "--subdomains", option) == 0
        asked = [p for _, p, _, _ in server.log]
    assert len(asked) == 9
    for path in asked:
        subdomain, _z, x, y = path.removesuffix(".png").strip("/").split("/")
        assert subdomain == expected[(int(x) + int(y)) % len(expected)]
    assert np.array_equal(
        decode_image(tmp_path / "map" / "img.png"), expected_crop(source_image(), _grid(19))
    )


@pytest.mark.parametrize("option", ["a b", "a_b,c", ",", "", "-a"])
def test_bad_subdomains_are_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str
) -> None:
    template = "http://127.0.0.1:9/{s}/{z}/{x}/{y}.png"
    assert _tiles(tmp_path, template, 19, "--subdomains", option) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--subdomains" in err, err
