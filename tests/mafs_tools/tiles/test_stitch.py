"""Maps at the edges of the world build, and a map too large is refused before any tile is
listed (issue 26: TB10, TB12, TB13, TB15, TB16, TB17)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from tileserver import encode

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import decode_image
from mafs_tools.errors import InputError
from mafs_tools.geo import Bounds, MapGeoref, Tile
from mafs_tools.tiles.stitch import MosaicPlan


def _colour(tile: Tile) -> tuple[int, int, int]:
    return (tile.x * 37 + 11) % 256, (tile.y * 53 + 7) % 256, (tile.z * 71 + 3) % 256


def _folder_for(root: Path, plan: MosaicPlan) -> Path:
    """A tile folder holding every tile of ``plan``, each one flat colour."""
    for tile in plan.tiles:
        path = root / str(tile.z) / str(tile.x) / f"{tile.y}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(encode(np.full((256, 256, 3), _colour(tile), np.uint8)))
    return root


EDGE_MAPS = [
    pytest.param("-180,-85.05,180,85.05", 0, id="TB10-whole-world-z0"),
    pytest.param("-179.9,-85,179.9,85", 0, id="TB12-inside-the-globe-z0"),
    pytest.param("-179.9,-85,179.9,85", 1, id="TB13-inside-the-globe-z1"),
    pytest.param("179.999,-16.5,179.99999,-16.49", 17, id="TB15-fiji-east"),
    pytest.param("-180,-16.5,-179.999,-16.49", 17, id="TB16-fiji-west"),
]


@pytest.mark.parametrize(("bbox", "zoom"), EDGE_MAPS)
def test_a_map_touching_the_antimeridian_or_the_poles_builds(
    tmp_path: Path, bbox: str, zoom: int
) -> None:
    box = Bounds(*(float(v) for v in bbox.split(",")))
    plan = MosaicPlan.for_georef(MapGeoref.from_bounds_at_zoom(box, zoom))
    source = _folder_for(tmp_path / "tiles", plan)
    out = tmp_path / "map"
    args = ["tiles", "--bbox", bbox, "--zoom", str(zoom), "--source", str(source)]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "map.json").read_text())
    assert info["bounds"]["west"] >= -180.0 and info["bounds"]["east"] <= 180.0
    assert (info["width"], info["height"]) == (plan.georef.width, plan.georef.height)
    image = decode_image(out / "img.png")
    # Every map pixel has the colour of the tile it lies in.
    for tile in plan.tiles:
        c0 = max(tile.x * 256 - plan.col0, 0)
        r0 = max(tile.y * 256 - plan.row0, 0)
        assert tuple(image[r0, c0]) == _colour(tile)
    assert main(["check", str(out)]) == 0


def test_a_map_of_ten_trillion_tiles_is_refused_up_front(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # TB17
    source = tmp_path / "tiles"
    (source / "0" / "0").mkdir(parents=True)
    (source / "0" / "0" / "0.png").write_bytes(encode(np.zeros((256, 256, 3), np.uint8)))
    start = time.monotonic()
    args = ["tiles", "--bbox", "-170,-80,170,80", "--zoom", "22", "--source", str(source)]
    assert main([*args, "--out", str(tmp_path / "map"), "--quiet"]) == 2
    assert time.monotonic() - start < 30  # refused, not listed: listing takes hours
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--max-tiles 16,384" in err, err
    assert "needs 12," in err and "tiles" in err, err  # 1.2e13 tiles, counted not listed
    assert not (tmp_path / "map").exists()


@pytest.mark.parametrize(("max_tiles", "code"), [(8, 2), (9, 0)])
def test_max_tiles_is_the_exact_bound(
    tmp_path: Path, tile_folder: Path, capsys: pytest.CaptureFixture[str], max_tiles: int,
    code: int,
) -> None:  # fmt: skip
    from tileserver import inner_bbox

    args = ["tiles", "--bbox", inner_bbox(), "--source", str(tile_folder), "--quiet"]
    assert main([*args, "--out", str(tmp_path / "map"), "--max-tiles", str(max_tiles)]) == code
    if code:
        err = capsys.readouterr().err.strip()
        assert "needs 9 tiles" in err and f"--max-tiles {max_tiles}" in err, err


def test_the_plan_counts_its_tiles_without_listing_them() -> None:
    from mafs_tools.tiles.stitch import DEFAULT_MAX_TILES

    georef = MapGeoref.from_bounds_at_zoom(Bounds(-170, -80, 170, 80), 22)
    plan = MosaicPlan.for_georef(georef)
    assert plan.tile_count == len(plan.tile_rows) * len(plan.tile_cols) > 10**13
    with pytest.raises(InputError, match="over --max-tiles"):
        plan.check_size(DEFAULT_MAX_TILES)
    small = MosaicPlan.for_georef(MapGeoref.from_bounds_at_zoom(Bounds(-170, -80, 170, 80), 2))
    assert small.check_size(DEFAULT_MAX_TILES).tile_count == len(small.tiles) == 16
