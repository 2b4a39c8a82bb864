"""Bad EISeg annotations are refused in one line before any mask is written.

Each row damages one part of a real EISeg folder (an image, ``label/labels.txt`` and the
COCO ``label/annotations.json`` EISeg writes, or its 0.5 JSON) or passes a bad ``--map``;
``mafs annotations convert`` must exit 2 with one line naming the file and the image,
category, annotation or label, leave the inputs byte-identical and write nothing.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from mafs_tools.cli.main import main

LABELS = "1 roof 230 120 60\n4 road 90 90 90\n7 tree 60 160 60\n"
SQUARE = [20, 10, 60, 10, 60, 50, 20, 50]
Case = Callable[[Path], tuple[list[object], list[str]]]


def _folder(root: Path) -> Path:
    """One 120 x 80 image ``a.jpg`` with its labels.txt and COCO file (two polygons)."""
    folder = root / "frames"
    (folder / "label").mkdir(parents=True)
    image = np.random.default_rng(0).integers(0, 255, (80, 120, 3), dtype=np.uint8)
    Image.fromarray(image).save(folder / "a.jpg")
    (folder / "label" / "labels.txt").write_text(LABELS)
    coco = {
        "images": [{"id": 1, "width": 120, "height": 80, "file_name": "a.jpg"}],
        "categories": [
            {"id": k, "name": n, "color": [k, k, k], "supercategory": ""}
            for k, n in ((1, "roof"), (4, "road"), (7, "tree"))
        ],
        "annotations": [
            {"id": 10, "image_id": 1, "category_id": 4, "segmentation": [[0, 40, 119, 40, 119, 60, 0, 60]]},
            {"id": 11, "image_id": 1, "category_id": 1, "segmentation": [SQUARE]},
        ],
    }  # fmt: skip
    _write(folder, coco)
    return folder


def _write(folder: Path, coco: dict[str, Any]) -> None:
    (folder / "label" / "annotations.json").write_text(json.dumps(coco))


def _coco(change: Callable[[dict[str, Any]], object], *named: str) -> Case:
    """Apply ``change`` to the COCO file; the error must name it and ``named``."""

    def case(folder: Path) -> tuple[list[object], list[str]]:
        path = folder / "label" / "annotations.json"
        coco = json.loads(path.read_text())
        change(coco)
        _write(folder, coco)
        return [], [str(path), *named]

    return case


def _image(**fields: object) -> Callable[[dict[str, Any]], object]:
    return lambda coco: coco["images"][0].update(fields)


def _annotation(**fields: object) -> Callable[[dict[str, Any]], object]:
    return lambda coco: coco["annotations"][1].update(fields)


def _category(category_id: object) -> Callable[[dict[str, Any]], object]:
    def change(coco: dict[str, Any]) -> None:
        coco["categories"].append({"id": category_id, "name": "odd", "color": [1, 2, 3]})
        coco["annotations"][1]["category_id"] = category_id

    return change


def _labels_txt(text: str, *named: str) -> Case:
    def case(folder: Path) -> tuple[list[object], list[str]]:
        (folder / "label" / "labels.txt").write_text(text)
        return [], [str(folder / "label" / "labels.txt"), *named]

    return case


def _option(option: str, value: str, *named: str) -> Case:
    return lambda folder: ([option, value], [*named])


def _same_stem(folder: Path) -> tuple[list[object], list[str]]:
    shutil.copy(folder / "a.jpg", folder / "a.png")
    return [], [str(folder / "a.jpg"), str(folder / "a.png"), "masks/a.png"]


def _native(points: list[list[float]], *named: str) -> Case:
    """An EISeg 0.5 ``label/a.json`` polygon list instead of the COCO file."""

    def case(folder: Path) -> tuple[list[object], list[str]]:
        (folder / "label" / "annotations.json").unlink()
        native = folder / "label" / "a.json"
        native.write_text(json.dumps([{"name": "x", "labelIdx": 1, "points": points}]))
        return [], [str(native), *named]

    return case


def _duplicate_image(coco: dict[str, Any]) -> None:
    coco["images"].append(dict(coco["images"][0], id=9999))


NAN = float("nan")
CASES: dict[str, Case] = {
    "image 10^6 x 10^6 px": _coco(_image(width=10**6, height=10**6), "'a.jpg'", "1000000x1000000"),
    "image width a string": _coco(_image(width="120"), "'a.jpg'", "width and height"),
    "image size not the real one": _coco(_image(width=130), "a.jpg", "120x80", "130x80"),
    "file_name listed twice": _coco(_duplicate_image, "'a.jpg' is listed twice", "9999"),
    "image id listed twice": _coco(
        lambda c: c["images"].append(dict(c["images"][0], file_name="b.jpg")), "image id 1"
    ),
    "category id 300": _coco(_category(300), "id 300", "1..255"),
    "category id -5": _coco(_category(-5), "id -5", "1..255"),
    "category id a string": _coco(_category("3"), "id '3'"),
    "category id listed twice": _coco(
        lambda c: c["categories"].append({"id": 4, "name": "lane"}), "category id 4", "twice"
    ),
    "category_id 300 without categories": _coco(
        lambda c: (c.pop("categories"), _annotation(category_id=300)(c)), "category_id 300"
    ),
    "polygon of 5 coordinates": _coco(
        _annotation(segmentation=[[1, 2, 3, 4, 5]]), "annotation 11", "5 coordinates"
    ),
    "polygon at 1e30": _coco(
        _annotation(segmentation=[[1e30, 1e30, -1e30, 5, 7, -1e30]]), "annotation 11", "off its"
    ),
    "polygon with NaN": _coco(
        _annotation(segmentation=[[NAN, 1, 5, 9, 7, 9]]), "annotation 11", "NaN or infinite"
    ),
    "polygon of strings": _coco(
        _annotation(segmentation=[["1", "2", "3", "4", "5", "6"]]), "annotation 11"
    ),
    "polygon past the image": _coco(
        _annotation(segmentation=[[0, 0, 130, 0, 130, 50]]), "annotation 11", "120x80"
    ),
    "RLE runs past the image": _coco(
        _annotation(segmentation={"counts": [0, 10**9, 5], "size": [80, 120]}), "9600 px"
    ),
    "RLE string of garbage": _coco(
        _annotation(segmentation={"counts": "\x7f" * 200 + "z" * 1100, "size": [80, 120]}),
        "annotation 11",
        "does not decode",
    ),
    "RLE of another size": _coco(
        _annotation(segmentation={"counts": [0, 10], "size": [10, 1]}), "RLE size [10, 1]"
    ),
    "labels.txt id listed twice": _labels_txt(
        "1 roof 230 120 60\n4 road 90 90 90\n4 water 0 0 255\n7 tree 60 160 60\n",
        ":3:",
        "label id 4 is listed twice (road and water)",
    ),
    "--map with no name": _option("--map", "=3", "--map", "'=3'"),
    "--map of an unknown label": _option("--map", "wall=1", "--map wall", "road, roof, tree"),
    "--map id 7": _option("--map", "road=7", "--map", "0..6"),
    "a.jpg and a.png": _same_stem,
    "EISeg 0.5 point NaN": _native([[1, 1], [NAN, 5], [9, 9]], "shape 1", "NaN"),
    "EISeg 0.5 point of three numbers": _native([[1, 1, 1], [5, 5], [9, 9]], "[x, y] pairs"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_annotations_are_refused_before_any_mask(name: str, tmp_path: Path, refused) -> None:
    folder = _folder(tmp_path)
    extra, named = CASES[name](folder)
    out = tmp_path / "dataset"
    refused(["annotations", "convert", folder, "--out", out, *extra], [folder], *named)
    assert not (out / "masks").exists()


def test_a_valid_folder_converts(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    out = tmp_path / "dataset"
    assert main(["annotations", "convert", str(folder), "--out", str(out), "--map", "Tree=3"]) == 0
    mask = np.asarray(Image.open(out / "masks" / "a.png"))
    assert mask[30, 40] == 5 and mask[55, 100] == 2 and mask[5, 5] == 255  # roof, road, none
