"""How map files land on disk: plain permissions (0666 less the umask) for every file of
every ``mafs tiles`` mode and for ``mafs segment``'s ``label.tif``; a write the file system
cannot take is one line, exit 2, and no partial file; a planted link is replaced, never
written through."""

from __future__ import annotations

import os
import resource
import signal
import stat
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from rasters import MERCATOR_TRANSFORM, noise, write_png, write_raster
from tileserver import inner_bbox

from mafs_tools.cli.main import main
from mafs_tools.geo import Bounds, MapGeoref
from mafs_tools.tiles.geotiff import read_geotiff_pixels, write_geotiff

Build = Callable[[Path, Path], tuple[list[str], Path]]
"""(tmp, tile folder) -> (mafs arguments, the map directory they write)."""


def _from_tiles(tmp: Path, tiles: Path) -> tuple[list[str], Path]:
    out = tmp / "tiles-map"
    bbox = inner_bbox()
    return ["tiles", "--bbox", bbox, "--zoom", "19", "--source", str(tiles), "--out", str(out),
            "--quiet"], out  # fmt: skip


def _from_geotiff(tmp: Path, tiles: Path) -> tuple[list[str], Path]:
    source = write_raster(tmp / "ortho.tif", noise((3, 400, 400)))
    out = tmp / "ortho-map"
    return ["tiles", "--from-geotiff", str(source), "--out", str(out), "--quiet"], out


def _from_corners(tmp: Path, tiles: Path) -> tuple[list[str], Path]:
    image = write_png(tmp / "image.png", noise((300, 360, 3)))
    out = tmp / "corner-map"
    corners = "60.17,24.94,60.168,24.944,60.166,24.941,60.168,24.937"
    return ["tiles", "--from-corners", str(image), "--corners", corners, "--out", str(out)], out


def _complete(tmp: Path, tiles: Path) -> tuple[list[str], Path]:
    out = tmp / "bare-map"
    write_raster(out / "img.tif", noise((3, 400, 400)), crs="EPSG:3857",
                 transform=MERCATOR_TRANSFORM)  # fmt: skip
    return ["tiles", "--complete", str(out)], out


BUILDS: dict[str, Build] = {
    "tiles": _from_tiles,
    "from-geotiff": _from_geotiff,
    "from-corners": _from_corners,
    "complete": _complete,
}


@pytest.fixture
def umask_027() -> Iterator[None]:
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


@pytest.mark.parametrize("mode", sorted(BUILDS))
def test_every_map_file_gets_plain_permissions(
    mode: str, tmp_path: Path, tile_folder: Path, umask_027: None
) -> None:
    args, out = BUILDS[mode](tmp_path, tile_folder)
    assert main(args) == 0
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert sorted(modes) == ["detail.txt", "img.png", "img.tif", "map.json"]
    written = {
        name: mode for name, mode in modes.items() if name != "img.tif" or mode != "complete"
    }
    assert set(written.values()) == {0o640}, modes


def test_a_label_geotiff_gets_plain_permissions_and_replaces_a_planted_link(
    tmp_path: Path, umask_027: None
) -> None:
    georef = MapGeoref.from_bounds_at_zoom(Bounds(24.93, 60.16, 24.932, 60.161), 18)
    labels = (noise((georef.height, georef.width)) % 7).astype(np.uint8)
    outside = tmp_path / "outside.txt"
    outside.write_text("not a map")
    map_dir = tmp_path / "map"
    map_dir.mkdir()
    (map_dir / "label.tif").symlink_to(outside)
    path = write_geotiff(map_dir / "label.tif", labels, georef)
    assert not path.is_symlink() and stat.S_IMODE(path.stat().st_mode) == 0o640
    assert np.array_equal(read_geotiff_pixels(path), labels)
    assert outside.read_text() == "not a map"
    assert sorted(p.name for p in map_dir.iterdir()) == ["label.tif"]


FILE_SIZE_LIMIT = 64 << 10
"""RLIMIT_FSIZE of the full-disk runs: the file system refuses any file past 64 KiB."""


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_SIZE_LIMIT, FILE_SIZE_LIMIT))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past it fails with EFBIG


@pytest.mark.parametrize("mode", sorted(BUILDS))
def test_a_write_the_file_system_refuses_is_one_line_and_leaves_nothing(
    mode: str, tmp_path: Path, tile_folder: Path
) -> None:
    args, out = BUILDS[mode](tmp_path, tile_folder)
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    run = subprocess.run(
        [sys.executable, "-m", "mafs_tools.cli.main", *args], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=300, preexec_fn=_limit_file_size,
    )  # fmt: skip
    err = run.stderr.strip()
    assert run.returncode == 2, err
    assert len(err.splitlines()) == 1, err
    assert "cannot write" in err and "size limit" in err and str(out) in err, err
    after = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    assert after == before
