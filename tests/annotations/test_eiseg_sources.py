"""A real EISeg export converts without a separately saved label list; bad EISeg files are
one-line errors naming the file (exit 2), never a traceback or a silent all-ignore mask."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mafs_tools.cli.main import main

CATEGORIES = [
    {"id": 3, "name": "roof", "color": [230, 120, 60], "supercategory": ""},
    {"id": 8, "name": "road", "color": [90, 90, 90], "supercategory": ""},
]
ROOF = [10, 10, 50, 10, 50, 40, 10, 40]
ROAD = [0, 50, 120, 50, 120, 70, 0, 70]


def _coco(annotations: list[dict] | None = None) -> dict:
    return {
        "categories": CATEGORIES,
        "images": [{"id": 1, "width": 120, "height": 80, "file_name": "a.jpg", "license": ""}],
        "annotations": annotations
        if annotations is not None
        else [
            {"id": 1, "iscrowd": 0, "image_id": 1, "category_id": 8, "segmentation": [ROAD]},
            {"id": 2, "iscrowd": 0, "image_id": 1, "category_id": 3, "segmentation": [ROOF]},
        ],
        "info": "",
        "licenses": [],
    }


def _export(root: Path, coco: dict | str | None = None, gray: bool = False) -> Path:
    """An EISeg output folder as EISeg 1.1.1 leaves it by default: no saved label list."""
    folder = root / "photos"
    (folder / "label").mkdir(parents=True)
    Image.fromarray(np.full((80, 120, 3), 128, dtype=np.uint8)).save(folder / "a.jpg")
    text = coco if isinstance(coco, str) else json.dumps(coco or _coco())
    (folder / "label" / "annotations.json").write_text(text)
    if gray:
        ids = np.zeros((80, 120), dtype=np.uint8)
        ids[50:70] = 8
        ids[10:40, 10:50] = 3
        Image.fromarray(ids).save(folder / "label" / "a.png")
    return folder


def _labelme(root: Path, with_list: bool) -> Path:
    folder = root / "photos"
    labelme = folder / "label" / "labelme"
    labelme.mkdir(parents=True)
    Image.fromarray(np.full((80, 120, 3), 128, dtype=np.uint8)).save(folder / "a.jpg")
    shapes = [
        {"label": "road", "points": [[0, 50], [120, 50], [120, 70], [0, 70]], "group_id": None,
         "shape_type": "polygon", "flags": {}},
        {"label": "roof", "points": [[10, 10], [50, 10], [50, 40], [10, 40]], "group_id": None,
         "shape_type": "polygon", "flags": {}},
    ]  # fmt: skip
    (labelme / "a_labelme.json").write_text(
        json.dumps(
            {
                "version": "1.1",
                "flags": {},
                "shapes": shapes,
                "imagePath": "/x/a.jpg",
                "imageData": "",
                "imageHeight": 80,
                "imageWidth": 120,
            }
        )
    )
    if with_list:
        (labelme / "labels.txt").write_text("__ignore__\nroad\nroof\n")
    return folder


def _expected() -> np.ndarray:
    mask = np.full((80, 120), 255, dtype=np.uint8)
    mask[50:71] = 2  # road
    mask[10:41, 10:51] = 5  # roof
    return mask


@pytest.mark.parametrize(
    "build",
    [
        pytest.param(lambda root: _export(root), id="coco categories, no labels.txt"),
        pytest.param(lambda root: _export(root, gray=True), id="grayscale + coco categories"),
        pytest.param(lambda root: _labelme(root, True), id="labelme labels.txt"),
        pytest.param(lambda root: _labelme(root, False), id="labelme json only"),
    ],
)
def test_a_real_eiseg_export_converts(build: Callable[[Path], Path], tmp_path: Path) -> None:
    folder = build(tmp_path)
    out = tmp_path / "dataset"
    assert main(["annotations", "convert", str(folder), "--out", str(out)]) == 0
    mask = np.asarray(Image.open(out / "masks" / "a.png"))
    assert np.mean(mask == _expected()) > 0.98


def test_labelme_labels_txt_in_label_folder_gets_ids_by_position(tmp_path: Path) -> None:
    folder = _export(tmp_path, gray=True)
    (folder / "label" / "annotations.json").unlink()
    (folder / "label" / "labels.txt").write_text("__ignore__\nroof\nroad\n")
    ids = np.asarray(Image.open(folder / "label" / "a.png")).copy()
    ids[ids == 3], ids[ids == 8] = 1, 2
    Image.fromarray(ids).save(folder / "label" / "a.png")
    out = tmp_path / "dataset"
    assert main(["annotations", "convert", str(folder), "--out", str(out)]) == 0
    assert np.mean(np.asarray(Image.open(out / "masks" / "a.png")) == _expected()) > 0.98


def _bad_coco(coco: dict | str) -> Callable[[Path], tuple[Path, Path]]:
    def build(root: Path) -> tuple[Path, Path]:
        folder = _export(root, coco)
        return folder, folder / "label" / "annotations.json"

    return build


def _bad_list(text: str) -> Callable[[Path], tuple[Path, Path]]:
    def build(root: Path) -> tuple[Path, Path]:
        folder = _export(root, gray=True)
        (folder / "label" / "labels.txt").write_text(text)
        return folder, folder / "label" / "labels.txt"

    return build


ANNOTATION = {"id": 7, "iscrowd": 0, "image_id": 1, "segmentation": [ROOF]}
BAD: dict[str, tuple[Callable[[Path], tuple[Path, Path]], str]] = {
    "category_id 999": (_bad_coco(_coco([{**ANNOTATION, "category_id": 999}])), "annotation 7"),
    "not JSON": (_bad_coco("{this is not json"), "not valid JSON"),
    "image without height": (
        _bad_coco({**_coco(), "images": [{"id": 1, "width": 120, "file_name": "a.jpg"}]}),
        "no height",
    ),
    "label id 300": (_bad_list("300 roof 230 120 60\n"), "1..255"),
    "colour 999": (_bad_list("3 roof 999 120 60\n"), "0..255"),
    "four fields": (_bad_list("3 roof 230 120\n8 road 90 90 90\n"), "expected '<id>"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_eiseg_files_are_one_line(name: str, tmp_path: Path, refused) -> None:
    build, problem = BAD[name]
    folder, bad_file = build(tmp_path)
    refused(
        ["annotations", "convert", str(folder), "--out", str(tmp_path / "dataset")],
        [folder],
        str(bad_file),
        problem,
    )
    assert not (tmp_path / "dataset" / "masks").exists()
