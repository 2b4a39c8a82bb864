"""Hostile tile servers on loopback: every answer is bounded in time, bytes and redirects,
and ends in a one-line exit-2 error naming the tile and what the server did (issue 26:
TL08, TL09, TL14, TL24, TL25)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from tileserver import TOP_LEFT, TileServer, expected_crop, source_image

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import decode_image
from mafs_tools.geo import MapGeoref, Tile, tile_bounds

FAST = ["--backoff", "0.01", "--retry-after-max", "1", "--quiet"]
TILE = f"{TOP_LEFT.z}/{TOP_LEFT.x}/{TOP_LEFT.y}"


def one_tile_bbox(tile: Tile = TOP_LEFT) -> str:
    """A W,S,E,N box inside one tile."""
    b = tile_bounds(tile)
    dx, dy = (b.east - b.west) / 8, (b.north - b.south) / 8
    return f"{b.west + dx},{b.south + dy},{b.east - dx},{b.north - dy}"


def _run(server: TileServer, tmp_path: Path, *extra: str) -> tuple[int, float]:
    args = ["tiles", "--bbox", one_tile_bbox(), "--zoom", str(TOP_LEFT.z), "--source",
            server.template, "--out", str(tmp_path / "map"), "--cache",
            str(tmp_path / "cache"), *FAST, *extra]  # fmt: skip
    start = time.monotonic()
    code = main(args)
    return code, time.monotonic() - start


# fault served for every request, options, what the one-line error must say, requests made
HOSTILE = [
    pytest.param("redirect", ["--retries", "3"], "redirected more than 5 times", 6, id="TL08-redirect-loop"),
    pytest.param("redirect_file", ["--retries", "3"], "redirected to a file: URL", 1, id="TL09-redirect-file"),
    pytest.param("drip", ["--timeout", "1", "--retries", "2"], "took longer than 1 s", 2, id="TL14-drip-body"),
    pytest.param("slow_headers", ["--timeout", "1", "--retries", "1"], "took longer than 1 s", 1, id="drip-headers"),
    pytest.param("huge", ["--retries", "3"], "declares 10,000,000,000 bytes", 1, id="TL24-10GB-declared"),
    pytest.param("endless", ["--retries", "3"], "body is over 8,388,608 bytes", 1, id="endless-body"),
    pytest.param("gzip_bomb", ["--retries", "3"], "inflates to over 8,388,608 bytes", 1, id="TL25-gzip-bomb"),
]  # fmt: skip


@pytest.mark.parametrize(("fault", "options", "needle", "requests"), HOSTILE)
def test_a_hostile_server_is_a_bounded_one_line_error(
    tile_server: TileServer, tmp_path: Path, capsys: pytest.CaptureFixture[str], fault: str,
    options: list[str], needle: str, requests: int,
) -> None:  # fmt: skip
    tile_server.always = fault
    code, elapsed = _run(tile_server, tmp_path, *options)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "unexpected" not in err, err
    assert f"{TILE} (" in err and needle in err, err
    # Not retried when retrying cannot help; bounded by --timeout where it is the limit.
    assert len(tile_server.log) == requests
    assert elapsed < 8.0  # the server's own drip limit is 10 s: the client cut it short
    assert not (tmp_path / "map").exists()
    assert not list((tmp_path / "cache").rglob("*.png"))


@pytest.mark.parametrize("fault", ["redirect", "gzip"])
def test_a_redirect_or_a_gzip_encoded_tile_is_followed_and_decoded(
    tile_server: TileServer, tmp_path: Path, fault: str
) -> None:
    tile_server.faults[(TOP_LEFT.z, TOP_LEFT.x, TOP_LEFT.y)] = [fault]
    code, _ = _run(tile_server, tmp_path)
    assert code == 0
    assert [what for _, what in tile_server.served(f"/{TILE}.png")] == (
        ["redirect", "tile"] if fault == "redirect" else ["gzip"]
    )
    west, south, east, north = (float(v) for v in one_tile_bbox().split(","))
    from mafs_tools.geo import Bounds

    georef = MapGeoref.from_bounds_at_zoom(Bounds(west, south, east, north), TOP_LEFT.z)
    image = decode_image(tmp_path / "map" / "img.png")
    assert np.array_equal(image, expected_crop(source_image(), georef))
    cached = tmp_path / "cache" / f"{TILE}.png"
    assert cached.read_bytes() == tile_server.tiles[TOP_LEFT]  # the decoded body is cached
