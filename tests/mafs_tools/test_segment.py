"""``mafs segment`` never replaces what exists without --force, never writes two images
into one mask, and keeps a route consistent with its manifest when it does replace."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mafs_tools.cli.main import main
from mafs_tools.dataset.labels import read_label_png
from mafs_tools.dataset.manifest import write_manifest

Case = Callable[[Path, Path, Path], tuple[list[object], list[Path], list[str]]]


def _map_with(name: str) -> Case:
    """A map folder holding only a user's ``name`` (label.png or label.tif) besides img.png."""

    def case(tmp: Path, route: Path, model: Path) -> tuple[list[object], list[Path], list[str]]:
        map_dir = tmp / "map"
        shutil.copytree(route / "map", map_dir)
        (map_dir / "label.png").unlink()
        (map_dir / name).write_bytes(b"a user's hand-corrected semantic map")
        return ["segment", model, map_dir], [map_dir], [str(map_dir / name), "--force"]

    return case


def _route_masks(tmp: Path, route: Path, model: Path) -> tuple[list[object], list[Path], list[str]]:
    mask = route / "route" / "labels" / "000000.png"
    return ["segment", model, route], [route], [str(mask), "and 2 more", "--force"]


def _folder_masks(
    tmp: Path, route: Path, model: Path
) -> tuple[list[object], list[Path], list[str]]:
    folder = tmp / "images"
    shutil.copytree(route / "route", folder, ignore=shutil.ignore_patterns("*.csv", "*.json"))
    return ["segment", model, folder], [folder], [str(folder / "labels" / "000000.png")]


def _out_masks(tmp: Path, route: Path, model: Path) -> tuple[list[object], list[Path], list[str]]:
    out = tmp / "mine"
    out.mkdir()
    (out / "000003.png").write_bytes(b"a mask drawn by hand")
    return ["segment", model, route, "--out", out], [route, out], [str(out / "000003.png")]


def _same_stem(tmp: Path, route: Path, model: Path) -> tuple[list[object], list[Path], list[str]]:
    folder = tmp / "images"
    folder.mkdir()
    for name in ("a.jpg", "a.png", "b.png"):
        Image.fromarray(np.full((36, 64, 3), 90, dtype=np.uint8)).save(folder / name)
    names = [str(folder / "a.jpg"), str(folder / "a.png"), str(folder / "labels" / "a.png")]
    return ["segment", model, folder], [folder], names


CASES: dict[str, Case] = {
    "map label.tif without --force": _map_with("label.tif"),
    "map label.png without --force": _map_with("label.png"),
    "route masks without --force": _route_masks,
    "image folder masks without --force": _folder_masks,
    "a mask in --out without --force": _out_masks,
    "a.jpg and a.png": _same_stem,
}


@pytest.mark.parametrize("name", list(CASES))
def test_segment_refuses_before_writing(name: str, tmp_path: Path, make_route, onnx_model, refused):
    route = make_route("site", frames=5)
    args, inputs, named = CASES[name](tmp_path, route, onnx_model("good"))
    refused(args, inputs, *named)


def test_route_masks_replaced_with_force_keep_the_manifest(
    tmp_path: Path, make_route, onnx_model, capsys
) -> None:
    route = make_route("site", frames=3)
    write_manifest(route)
    before = read_label_png(route / "route" / "labels" / "000001.png")
    assert main(["segment", str(onnx_model("good")), str(route), "--force"]) == 0
    after = read_label_png(route / "route" / "labels" / "000001.png")
    assert after.shape == before.shape and not np.array_equal(after, before)
    capsys.readouterr()
    assert main(["check", str(route)]) == 0, capsys.readouterr().out


def test_a_map_inside_a_route_segmented_with_force_keeps_the_manifest(
    tmp_path: Path, make_route, onnx_model, capsys
) -> None:
    route = make_route("site", frames=3)
    write_manifest(route)
    assert main(["segment", str(onnx_model("good")), str(route / "map"), "--force"]) == 0
    labels = read_label_png(route / "map" / "label.png")
    assert labels.shape == (512, 512) and len(np.unique(labels)) > 1
    assert (route / "map" / "label.tif").is_file()
    capsys.readouterr()
    assert main(["check", str(route)]) == 0, capsys.readouterr().out
