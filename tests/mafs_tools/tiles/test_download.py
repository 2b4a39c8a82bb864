from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from tileserver import (
    TileServer,
    expected_crop,
    inner_bbox,
    png_header_only,
    source_image,
)

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import decode_image
from mafs_tools.geo import Bounds, MapGeoref
from mafs_tools.tiles.download import DownloadConfig, RetryPolicy, TileCache, TileDownloader
from mafs_tools.tiles.geotiff import read_geotiff_georef, read_geotiff_pixels
from mafs_tools.tiles.sources import UrlTemplate
from mafs_tools.tiles.stitch import MosaicPlan

FAST = ["--backoff", "0.01", "--retry-after-max", "2", "--timeout", "5", "--quiet"]


def _georef(bbox: str) -> MapGeoref:
    west, south, east, north = (float(v) for v in bbox.split(","))
    return MapGeoref.from_bounds_at_zoom(Bounds(west, south, east, north), 19)


def _tiles_args(server: TileServer, bbox: str, out: Path, cache: Path) -> list[str]:
    return ["tiles", "--bbox", bbox, "--zoom", "19", "--source", server.template, "--out",
            str(out), "--cache", str(cache), *FAST]  # fmt: skip


def test_faulty_server_gives_the_source_pixel_for_pixel(
    tile_server: TileServer, tmp_path: Path
) -> None:
    bbox = inner_bbox()
    georef = _georef(bbox)
    tiles = MosaicPlan.for_georef(georef).tiles
    assert len(tiles) == 9
    names = [f"/{t.z}/{t.x}/{t.y}.png" for t in tiles]
    faults = ["429", "500", "drop", "truncated_jpeg", "html"]
    for tile, fault in zip(tiles, faults, strict=False):
        tile_server.faults[(tile.z, tile.x, tile.y)] = [fault]
    tile_server.faults[(tiles[5].z, tiles[5].x, tiles[5].y)] = ["html", "truncated_jpeg", "500"]
    out, cache = tmp_path / "map", tmp_path / "cache"
    args = _tiles_args(tile_server, bbox, out, cache)
    assert main([*args, "--user-agent", "mafs-test/1.0"]) == 0

    expected = expected_crop(source_image(), georef)
    assert np.array_equal(decode_image(out / "img.png"), expected)
    assert np.array_equal(read_geotiff_pixels(out / "img.tif"), expected)
    assert read_geotiff_georef(out / "img.tif") == MapGeoref(
        georef.width, georef.height, georef.bounds
    ) or np.allclose(
        list(read_geotiff_georef(out / "img.tif").bounds.as_dict().values()),
        list(georef.bounds.as_dict().values()),
        atol=1e-9,
    )
    info = json.loads((out / "map.json").read_text())
    assert info["width"] == georef.width and info["zoom"] == 19 and "missing_tiles" not in info
    assert (out / "detail.txt").is_file()
    # Each faulty tile was asked again until it came whole; Retry-After: 1 was honoured.
    for name, fault in zip(names, faults, strict=False):
        served = tile_server.served(name)
        assert [what for _, what in served][-1] == "tile", (name, served)
        assert served[0][1] == fault
    times = [t for t, _ in tile_server.served(names[0])]
    assert times[1] - times[0] >= 0.9
    assert [w for _, w in tile_server.served(names[5])] == ["html", "truncated_jpeg", "500", "tile"]
    assert {ua for *_, ua in tile_server.log} == {"mafs-test/1.0"}
    # The cache holds exactly the tiles, each byte-identical to the served PNG and with its
    # SHA-256 beside it; no debris.
    cached = sorted(p for p in cache.rglob("*") if p.is_file())
    assert len(cached) == 2 * 9
    for tile in tiles:
        path = cache / str(tile.z) / str(tile.x) / f"{tile.y}.png"
        assert path.read_bytes() == tile_server.tiles[tile]
        digest = hashlib.sha256(tile_server.tiles[tile]).hexdigest()
        assert path.with_name(path.name + ".sha256").read_text() == digest
    # Nothing left beside the output either.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "map"]


def test_interrupted_download_resumes_from_the_cache(
    tile_server: TileServer, tmp_path: Path
) -> None:
    bbox = inner_bbox()
    tiles = MosaicPlan.for_georef(_georef(bbox)).tiles
    broken = tiles[4:]
    for tile in broken:
        tile_server.faults[(tile.z, tile.x, tile.y)] = ["503"] * 3
    out, cache = tmp_path / "map", tmp_path / "cache"
    args = _tiles_args(tile_server, bbox, out, cache)
    assert main([*args, "--retries", "2"]) == 2
    assert not out.exists()
    assert len([p for p in cache.rglob("*.png")]) == 4
    first_run = len(tile_server.log)
    assert main([*args, "--retries", "2"]) == 0
    second = [path for _, path, what, _ in tile_server.log[first_run:]]
    # Only the five tiles that were missing were asked for again (one 503 left each).
    assert sorted(set(second)) == sorted(f"/{t.z}/{t.x}/{t.y}.png" for t in broken)
    assert len(second) == 2 * len(broken)
    assert np.array_equal(
        decode_image(out / "img.png"), expected_crop(source_image(), _georef(bbox))
    )


def test_missing_tiles_are_listed_or_filled_and_recorded(
    tile_server: TileServer, tmp_path: Path, capsys
) -> None:
    bbox = inner_bbox()
    georef = _georef(bbox)
    plan = MosaicPlan.for_georef(georef)
    gone = plan.tiles[2]
    del tile_server.tiles[gone]
    out, cache = tmp_path / "map", tmp_path / "cache"
    args = _tiles_args(tile_server, bbox, out, cache)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"19/{gone.x}/{gone.y} (HTTP 404" in err and "--allow-missing" in err
    assert not out.exists()
    assert main([*args, "--allow-missing", "--fill", "10,20,30"]) == 0
    info = json.loads((out / "map.json").read_text())
    assert info["missing_tiles"] == [f"19/{gone.x}/{gone.y}"]
    assert info["missing_tile_fill"] == [10, 20, 30]
    image = decode_image(out / "img.png")
    expected = expected_crop(source_image(), georef).copy()
    c0 = gone.x * 256 - plan.col0
    r0 = gone.y * 256 - plan.row0
    rows = slice(max(r0, 0), r0 + 256)
    cols = slice(max(c0, 0), c0 + 256)
    expected[rows, cols] = (10, 20, 30)
    assert np.array_equal(image, expected)
    assert (image == (10, 20, 30)).all(axis=2).sum() >= 256 * 40


def test_server_refusing_everything_is_a_one_line_error(
    tile_server: TileServer, tmp_path: Path, capsys
) -> None:
    tile_server.always = "refuse"
    out = tmp_path / "map"
    assert main(_tiles_args(tile_server, inner_bbox(), out, tmp_path / "cache")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no tile could be fetched" in err and "403" in err
    assert not out.exists() and not list((tmp_path / "cache").rglob("*.png"))
    assert len(tile_server.log) == 9  # a refusal is not retried


def test_server_failing_everything_gives_up_early(tile_server: TileServer, tmp_path: Path) -> None:
    tile_server.always = "500"
    template = UrlTemplate(tile_server.template)
    policy = RetryPolicy(attempts=2, backoff_base_s=0.0)
    downloader = TileDownloader(
        template, TileCache(tmp_path), DownloadConfig(concurrency=1, retry=policy, give_up_after=3)
    )
    tiles = MosaicPlan.for_georef(_georef(inner_bbox())).tiles
    report = downloader.download(tiles, progress=False)
    assert report.fetched == 0 and len(report.missing) == 9
    assert len(tile_server.log) == 3 * 2
    assert sum("not tried" in why for why in report.missing.values()) == 6


def test_retry_policy_backoff_is_capped() -> None:
    policy = RetryPolicy(backoff_base_s=0.5, backoff_max_s=3.0)
    assert [policy.backoff_s(k) for k in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    with pytest.raises(ValueError):
        RetryPolicy(attempts=0)


# ----------------------------------------------------------------------------- cache integrity
# issue 26: TC_poison, TC_poisonbomb, TC_poisonvalid


def _magenta() -> bytes:
    from tileserver import encode

    return encode(np.full((256, 256, 3), (255, 0, 255), np.uint8))


def _drop_hash(path: Path) -> None:
    path.with_name(path.name + ".sha256").unlink()


# how a cached tile is spoiled between two runs
POISONS = [
    pytest.param(lambda p: p.write_bytes(b"<html>blocked</html>"), id="TC_poison-html"),
    pytest.param(
        lambda p: p.write_bytes(png_header_only(15000, 15000)), id="TC_poisonbomb-15000px"
    ),
    pytest.param(lambda p: p.write_bytes(_magenta()), id="TC_poisonvalid-other-tile"),
    pytest.param(lambda p: p.write_bytes(p.read_bytes()[:300]), id="truncated"),
    pytest.param(_drop_hash, id="no-hash-file"),
    pytest.param(lambda p: p.with_name(p.name + ".sha256").write_text("0" * 64), id="wrong-hash"),
]


@pytest.mark.parametrize("poison", POISONS)
def test_a_spoiled_cached_tile_is_fetched_again(
    tile_server: TileServer, tmp_path: Path, poison
) -> None:
    bbox = inner_bbox()
    out, cache = tmp_path / "map", tmp_path / "cache"
    args = _tiles_args(tile_server, bbox, out, cache)
    assert main(args) == 0
    tile = MosaicPlan.for_georef(_georef(bbox)).tiles[4]
    cached = cache / str(tile.z) / str(tile.x) / f"{tile.y}.png"
    poison(cached)
    asked = len(tile_server.log)
    assert main([*args, "--force"]) == 0
    # Only the spoiled tile was asked for again; the map and the cache are right again.
    assert [path for _, path, _, _ in tile_server.log[asked:]] == [
        f"/{tile.z}/{tile.x}/{tile.y}.png"
    ]
    assert np.array_equal(
        decode_image(out / "img.png"), expected_crop(source_image(), _georef(bbox))
    )
    assert cached.read_bytes() == tile_server.tiles[tile]


def test_a_spoiled_cached_tile_that_cannot_be_fetched_names_the_cache_file(
    tile_server: TileServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bbox = inner_bbox()
    out, cache = tmp_path / "map", tmp_path / "cache"
    args = _tiles_args(tile_server, bbox, out, cache)
    assert main(args) == 0
    tile = MosaicPlan.for_georef(_georef(bbox)).tiles[0]
    cached = cache / str(tile.z) / str(tile.x) / f"{tile.y}.png"
    cached.write_bytes(_magenta())
    tile_server.always = "503"
    capsys.readouterr()
    assert main([*args, "--force", "--retries", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"{tile.z}/{tile.x}/{tile.y} (HTTP 503" in err, err
    assert f"the cached copy {cached} does not match its SHA-256" in err and "delete it" in err, err


def test_the_cache_checks_a_tile_when_it_is_read(tmp_path: Path) -> None:
    from mafs_tools.errors import TileError
    from mafs_tools.geo import Tile

    cache = TileCache(tmp_path)
    tile = Tile(1, 2, 3)
    data = _magenta()
    path = cache.put(tile, data, ".png")
    assert cache.read(tile) == data and cache.verified(tile)
    assert cache.read(Tile(0, 0, 3)) is None and not cache.verified(Tile(0, 0, 3))
    path.write_bytes(data[:-1] + b"\0")  # changed after the check of the download
    with pytest.raises(TileError, match=f"the cached copy {path} does not match its SHA-256"):
        cache.read(tile)
    # A newer format of the tile replaces the old one and its hash.
    jpeg = cache.put(tile, b"jpeg bytes", ".jpg")
    assert not path.exists() and not path.with_name(path.name + ".sha256").exists()
    assert cache.read(tile) == b"jpeg bytes" and jpeg.suffix == ".jpg"
