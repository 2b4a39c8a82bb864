"""Each EISeg output variant, written in the test, converts to the same mafs mask."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from annotations.eiseg import class_mapping, read_annotation, read_label_list
from mafs_tools.cli.main import main
from mafs_tools.errors import FormatError

LABELS = "1 roof 230 120 60\n4 road 90 90 90 \n7 tree 60 160 60\n9 car 240 200 30\n"
# Polygons in label-list order: a road band, a roof square over it, a tree, a car on the road.
POLYGONS = [
    (4, [[0, 40], [120, 40], [120, 60], [0, 60]]),
    (1, [[20, 10], [60, 10], [60, 50], [20, 50]]),
    (7, [[80, 0], [110, 0], [110, 30], [80, 30]]),
    (9, [[90, 45], [100, 45], [100, 55], [90, 55]]),
]
EXPECTED_MAFS = {1: 5, 4: 2, 7: 3, 9: 4, 0: 255}


LIST_ORDER = [1, 4, 7, 9]


def _ids() -> np.ndarray:
    """The mask EISeg paints: polygons in label-list order, later labels win overlaps."""
    ids = np.zeros((80, 120), dtype=np.uint8)
    for label, points in sorted(POLYGONS, key=lambda item: LIST_ORDER.index(item[0])):
        cv2.fillPoly(ids, [np.asarray(points, dtype=np.int32)], label)
    return ids


def _folder(tmp_path: Path, variant: str) -> Path:
    folder = tmp_path / variant
    (folder / "label").mkdir(parents=True)
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (80, 120, 3), dtype=np.uint8)).save(
        folder / "a.jpg"
    )
    (folder / "label" / "labels.txt").write_text(LABELS)
    ids = _ids()
    colours = {1: (230, 120, 60), 4: (90, 90, 90), 7: (60, 160, 60), 9: (240, 200, 30)}
    if variant == "grayscale":
        Image.fromarray(ids).save(folder / "label" / "a.png")
    elif variant == "pseudo-rgb":
        rgb = np.zeros((*ids.shape, 3), dtype=np.uint8)
        for label, colour in colours.items():
            rgb[ids == label] = colour
        Image.fromarray(rgb).save(folder / "label" / "a_pseudo.png")
    elif variant == "pseudo-palette":  # PaddleSeg develop: ids as pixels, palette by list position
        image = Image.fromarray(ids, mode="P")
        image.putpalette([0, 0, 0] + [c for i in range(1, 256) for c in ((i * 37) % 256, 0, 0)])
        image.save(folder / "label" / "a_pseudo.png")
    elif variant == "coco":
        annotations = [
            {"id": i, "iscrowd": 0, "image_id": 1, "category_id": label,
             "segmentation": [[c for point in points for c in point]], "area": 1.0, "bbox": [0, 0, 1, 1]}
            for i, (label, points) in enumerate(POLYGONS)
        ]  # fmt: skip
        coco = {
            "categories": [{"id": k, "name": n, "color": list(colours[k]), "supercategory": ""}
                           for k, n in ((1, "roof"), (4, "road"), (7, "tree"), (9, "car"))],
            "images": [{"id": 1, "width": 120, "height": 80, "file_name": "a.jpg"}],
            "annotations": annotations, "info": "", "licenses": [],
        }  # fmt: skip
        (folder / "label" / "annotations.json").write_text(json.dumps(coco))
    elif variant == "eiseg-0.5":
        items = [
            {"name": "x", "labelIdx": label, "color": [0, 0, 0], "points": points}
            for label, points in POLYGONS
        ]
        (folder / "label" / "a.json").write_text(json.dumps(items))
    return folder


@pytest.mark.parametrize(
    "variant", ["grayscale", "pseudo-rgb", "pseudo-palette", "coco", "eiseg-0.5"]
)
def test_every_variant_converts_to_the_same_mask(tmp_path: Path, variant: str) -> None:
    folder = _folder(tmp_path, variant)
    labels = read_label_list(folder / "label" / "labels.txt")
    annotation = read_annotation(folder / "a.jpg", labels=labels)
    ids = _ids()
    assert np.mean(annotation.ids == ids) > 0.99  # polygon rasterisation may differ on edges
    out = tmp_path / f"{variant}-out"
    assert main(["annotations", "convert", str(folder), "--out", str(out)]) == 0
    mask = np.asarray(Image.open(out / "masks" / "a.png"))
    expected = np.vectorize(EXPECTED_MAFS.get)(ids)
    assert np.mean(mask == expected) > 0.99
    stats = json.loads((out / "stats.json").read_text())
    assert stats["images"] == 1 and stats["pixels"]["roof"] > 1000
    assert (out / "images" / "a.jpg").is_file()


def test_unknown_colours_and_names_are_reported(tmp_path: Path) -> None:
    folder = _folder(tmp_path, "pseudo-rgb")
    pseudo = folder / "label" / "a_pseudo.png"
    rgb = np.asarray(Image.open(pseudo)).copy()
    rgb[0, 0] = (1, 2, 3)
    Image.fromarray(rgb).save(pseudo)
    with pytest.raises(FormatError, match=r"colours of no label, e.g. \[\[1, 2, 3\]\]"):
        read_annotation(folder / "a.jpg", labels=read_label_list(folder / "label" / "labels.txt"))
    (tmp_path / "bad.txt").write_text("1 roof 1 2\n")
    with pytest.raises(FormatError, match=r"bad.txt:1: expected"):
        read_label_list(tmp_path / "bad.txt")
    labels = read_label_list(folder / "label" / "labels.txt")
    with pytest.raises(FormatError, match="matches no mafs class"):
        class_mapping([*labels, type(labels[0])(11, "zebra", (1, 1, 1))])
    assert class_mapping([type(labels[0])(11, "zebra", (1, 1, 1))], {"zebra": 0})[11] == 0


@pytest.mark.parametrize("compressed", [True, False], ids=["rle-string", "rle-runs"])
def test_coco_rle_regions_decode_exactly(tmp_path: Path, compressed: bool) -> None:
    from pycocotools import mask as coco_mask

    folder = _folder(tmp_path, "coco")
    path = folder / "label" / "annotations.json"
    coco = json.loads(path.read_text())
    crowd = np.zeros((80, 120), dtype=np.uint8)
    crowd[5:25, 30:115] = 1  # a crowd of trees over the roof and the first tree
    crowd[70:78, 3:9] = 1
    if compressed:
        rle = coco_mask.encode(np.asfortranarray(crowd))
        segmentation = {"counts": rle["counts"].decode("ascii"), "size": list(rle["size"])}
    else:  # uncompressed: run lengths in column-major order, starting with a 0-run
        flat = crowd.flatten(order="F")
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flat, [1 - flat[-1]]])))
        segmentation = {"counts": np.diff(np.concatenate([[0], edges])).tolist(), "size": [80, 120]}
    coco["annotations"].append(
        {"id": 99, "iscrowd": 1, "image_id": 1, "category_id": 7, "segmentation": segmentation,
         "area": float(crowd.sum()), "bbox": [3, 5, 112, 73]}
    )  # fmt: skip
    path.write_text(json.dumps(coco))
    labels = read_label_list(folder / "label" / "labels.txt")
    ids = read_annotation(folder / "a.jpg", labels=labels).ids
    expected = _ids()
    # tree (7) is painted after roof (1) and road (4) and before car (9), in list order
    under_car = (expected == 9) & (crowd == 1)
    expected[(crowd == 1) & ~under_car] = 7
    assert np.array_equal(ids, expected)


def test_coco_rle_of_the_wrong_size_is_refused(tmp_path: Path) -> None:
    folder = _folder(tmp_path, "coco")
    path = folder / "label" / "annotations.json"
    coco = json.loads(path.read_text())
    coco["annotations"][0]["segmentation"] = {"counts": [0, 10], "size": [10, 1]}
    path.write_text(json.dumps(coco))
    with pytest.raises(FormatError, match=r"annotation 0: RLE size \[10, 1\] is not .*\[80, 120\]"):
        read_annotation(folder / "a.jpg", labels=read_label_list(folder / "label" / "labels.txt"))
