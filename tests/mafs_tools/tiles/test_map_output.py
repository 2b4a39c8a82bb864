"""Inputs are never outputs: every ``mafs tiles`` mode against what already lies in ``--out``.

Each row sets up a folder, runs the real CLI in-process and states the exit code, what the
one-line error names, and which files must come out byte-identical. ``--force`` replaces
only the files ``mafs tiles`` writes; label files are kept where the grid stays the same
and the rebuild is refused where it changes; an input inside ``--out`` is never touched.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rasters import MERCATOR_TRANSFORM, gradient, noise, write_png, write_raster
from tileserver import inner_bbox

from mafs_tools.cli.main import main


@dataclass
class Case:
    args: list[str]
    rc: int
    needles: list[str] = field(default_factory=list)
    kept: list[Path] = field(default_factory=list)
    """Files that must be byte-identical after the run."""
    written: list[Path] = field(default_factory=list)
    """Files the run must have (re)written."""


Setup = Callable[[Path, Path], Case]
TILE_ARGS = ["--zoom", "19", "--quiet"]
CORNERS = ["--corners", "60.17,24.94,60.169,24.942"]


def _tiles(tiles: Path, out: Path, *extra: str, margin: float = 40.0) -> list[str]:
    bbox = inner_bbox(margin_px=margin)
    return ["tiles", "--bbox", bbox, "--source", str(tiles), "--out", str(out), *TILE_ARGS, *extra]


def _built(tiles: Path, out: Path) -> Path:
    """``out`` holding a map built from the tile folder (the default grid)."""
    assert main(_tiles(tiles, out)) == 0
    return out


def _ortho(path: Path) -> Path:
    return write_raster(path, noise((3, 40, 40)))


def geotiff_named_label_tif_inside_out(tmp: Path, tiles: Path) -> Case:  # DL01
    source = _ortho(tmp / "d" / "label.tif")
    args = ["tiles", "--from-geotiff", str(source), "--out", str(tmp / "d"), "--quiet"]
    return Case(args, 2, ["--out", "contains the input", "label.tif"], [source])


def geotiff_inside_out_beside_a_label_png(tmp: Path, tiles: Path) -> Case:  # DL02
    source = _ortho(tmp / "d" / "ortho.tif")
    label = write_png(tmp / "d" / "label.png", noise((30, 30)) % 7)
    args = ["tiles", "--from-geotiff", str(source), "--out", str(tmp / "d"), "--quiet"]
    return Case(args, 2, ["contains the input", "ortho.tif"], [source, label])


def geotiff_named_img_tif_inside_out_with_force(tmp: Path, tiles: Path) -> Case:
    source = _ortho(tmp / "d" / "img.tif")
    args = ["tiles", "--from-geotiff", str(source), "--out", str(tmp / "d"), "--force"]
    return Case(args, 2, ["contains the input", "img.tif"], [source])


def corners_image_named_label_png_inside_out(tmp: Path, tiles: Path) -> Case:  # DL03
    source = write_png(tmp / "d" / "label.png", noise((100, 120, 3)))
    args = ["tiles", "--from-corners", str(source), *CORNERS, "--out", str(tmp / "d")]
    return Case(args, 2, ["contains the input", "label.png"], [source])


def corners_image_is_the_out(tmp: Path, tiles: Path) -> Case:
    source = write_png(tmp / "image.png", noise((100, 120, 3)))
    args = ["tiles", "--from-corners", str(source), *CORNERS, "--out", str(source), "--force"]
    return Case(args, 2, ["is the input"], [source])


def tiles_into_a_folder_holding_only_a_label_png(tmp: Path, tiles: Path) -> Case:  # DL04
    label = write_png(tmp / "map" / "label.png", noise((30, 30)) % 7)
    return Case(_tiles(tiles, tmp / "map"), 2, ["label.png", "--force"], [label])


def tiles_over_someone_elses_img_png(tmp: Path, tiles: Path) -> Case:
    image = write_png(tmp / "map" / "img.png", noise((30, 30, 3)))
    return Case(_tiles(tiles, tmp / "map"), 2, ["img.png", "--force"], [image])


def force_with_a_label_png_and_no_map_json(tmp: Path, tiles: Path) -> Case:
    label = write_png(tmp / "map" / "label.png", noise((30, 30)) % 7)
    args = _tiles(tiles, tmp / "map", "--force")
    return Case(args, 2, ["label.png", "no readable map.json"], [label])


def force_onto_another_grid_with_labels(tmp: Path, tiles: Path) -> Case:
    out = _built(tiles, tmp / "map")
    label = write_png(out / "label.png", noise((30, 30)) % 7)
    args = _tiles(tiles, out, "--force", margin=80.0)
    return Case(args, 2, ["label.png", "would not fit"], [label, out / "img.png", out / "map.json"])


def force_on_the_same_grid_keeps_the_labels(tmp: Path, tiles: Path) -> Case:
    out = _built(tiles, tmp / "map")
    labels = [write_png(out / n, noise((30, 30)) % 7) for n in ("label.png", "label_preview.png")]
    labels.append(write_raster(out / "label.tif", noise((30, 30)) % 7))
    (out / "img.png").write_bytes(b"an old image")
    return Case(_tiles(tiles, out, "--force"), 0, [], labels, [out / "img.png"])


def geotiff_import_leaves_other_files_alone(tmp: Path, tiles: Path) -> Case:
    notes = tmp / "map" / "notes.txt"
    notes.parent.mkdir()
    notes.write_text("field notes")
    source = _ortho(tmp / "ortho.tif")
    args = ["tiles", "--from-geotiff", str(source), "--out", str(tmp / "map"), "--quiet"]
    return Case(args, 0, [], [notes, source], [tmp / "map" / "img.tif"])


def tiles_out_inside_the_tile_folder(tmp: Path, tiles: Path) -> Case:
    some_tile = next(tiles.rglob("*.png"))
    return Case(_tiles(tiles, tiles / "map"), 2, ["lies inside the input"], [some_tile])


def complete_keeps_its_img_tif_and_a_detail_txt(tmp: Path, tiles: Path) -> Case:
    folder = tmp / "map"
    tif = write_raster(folder / "img.tif", noise((3, 64, 64)), crs="EPSG:3857",
                       transform=MERCATOR_TRANSFORM)  # fmt: skip
    detail = folder / "detail.txt"
    detail.write_text("longitude_min: 24.9\n")
    args = ["tiles", "--complete", str(folder)]
    return Case(args, 0, [], [tif, detail], [folder / "map.json", folder / "img.png"])


def complete_with_force_never_writes_its_img_tif(tmp: Path, tiles: Path) -> Case:
    folder = tmp / "map"
    tif = write_raster(folder / "img.tif", noise((3, 64, 64)), crs="EPSG:3857",
                       transform=MERCATOR_TRANSFORM)  # fmt: skip
    assert main(["tiles", "--complete", str(folder)]) == 0
    label = write_png(folder / "label.png", noise((64, 64)) % 7)
    (folder / "img.png").write_bytes(b"an old image")
    args = ["tiles", "--complete", str(folder), "--force"]
    return Case(args, 0, [], [tif, label], [folder / "img.png"])


CASES: dict[str, Setup] = {
    f.__name__: f
    for f in (
        geotiff_named_label_tif_inside_out,
        geotiff_inside_out_beside_a_label_png,
        geotiff_named_img_tif_inside_out_with_force,
        corners_image_named_label_png_inside_out,
        corners_image_is_the_out,
        tiles_into_a_folder_holding_only_a_label_png,
        tiles_over_someone_elses_img_png,
        force_with_a_label_png_and_no_map_json,
        force_onto_another_grid_with_labels,
        force_on_the_same_grid_keeps_the_labels,
        geotiff_import_leaves_other_files_alone,
        tiles_out_inside_the_tile_folder,
        complete_keeps_its_img_tif_and_a_detail_txt,
        complete_with_force_never_writes_its_img_tif,
    )
}


def _snapshot(paths: list[Path]) -> dict[Path, bytes | None]:
    return {p: p.read_bytes() if p.is_file() else None for p in paths}


def _leftovers(root: Path) -> list[str]:
    """Staging folders, temp files and lock files a run left anywhere under ``root``."""
    return sorted(
        p.relative_to(root).as_posix()
        for p in root.rglob("*")
        if ".partial-" in p.name or p.name.endswith((".part", ".mafs-lock"))
    )


@pytest.mark.parametrize("name", sorted(CASES))
def test_tiles_never_deletes_or_replaces_what_it_does_not_own(
    name: str, tmp_path: Path, tile_folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    case = CASES[name](tmp_path, tile_folder)
    before = _snapshot(case.kept)
    assert all(content is not None for content in before.values()), "a kept file is missing"
    written = _snapshot(case.written)
    capsys.readouterr()
    assert main(case.args) == case.rc
    err = capsys.readouterr().err.strip()
    if case.rc:
        assert len(err.splitlines()) == 1, err
        for needle in case.needles:
            assert needle in err, err
    else:
        assert err == ""
    assert _snapshot(case.kept) == before
    for path, old in written.items():
        assert path.is_file() and path.read_bytes() != old, f"{path} was not (re)written"
    assert _leftovers(tmp_path) == []


def test_a_staging_folder_left_by_a_killed_run_is_removed_by_the_next(
    tmp_path: Path,
) -> None:
    out = tmp_path / "map"
    source = write_raster(tmp_path / "ortho.tif", gradient())
    # What `kill -9` during the PNG conversion leaves beside --out.
    stale = tmp_path / ".map.partial-k1ll3d00"
    (stale / ".img.png.abcdefgh.part").mkdir(parents=True)
    (stale / ".img.png.abcdefgh.part" / "img.png").write_bytes(b"\x89PNG half")
    (stale / "img.tif").write_bytes(b"II*\x00 a whole GeoTIFF")
    # A folder of that shape holding something else is not ours: it stays.
    foreign = tmp_path / ".map.partial-n0tmine0"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("keep me")
    assert main(["tiles", "--from-geotiff", str(source), "--out", str(out), "--quiet"]) == 0
    assert not stale.exists()
    assert (foreign / "thesis.tex").read_text() == "keep me"
    assert sorted(p.name for p in out.iterdir()) == ["detail.txt", "img.png", "img.tif", "map.json"]
    assert np.asarray(Image.open(out / "img.png")).max() > 0
