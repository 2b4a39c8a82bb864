"""EISeg annotations of a simulated route, written the way EISeg writes them.

A stand-in for a person annotating frames in EISeg: the simulator's true views
(``route/labels_true/``) play the annotator's polygons. For a subset of frames it writes,
into one image folder, the frame and EISeg's files in ``label/`` (see
``docs/eiseg-formats.md``): the grayscale ``<stem>.png`` (pixel = label id, 0 unlabelled),
the RGB pseudo-colour ``<stem>_pseudo.png`` (EISeg 1.1.1), the label list ``labels.txt``
(``<id> <name> <r> <g> <b> `` with EISeg's trailing space) and the folder's COCO
``annotations.json`` (one polygon per annotation). The label ids are an annotator's own
numbering, not mafs class ids, so ``mafs annotations convert`` maps them by name.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from annotations.eiseg import Label
from mafs_tools.classes import SemanticClass
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import (
    atomic_write_image,
    atomic_write_json,
    atomic_write_text,
    link_or_copy,
)
from mafs_tools.dataset.labels import read_label_png
from mafs_tools.errors import DatasetError, MissingFileError

ANNOTATOR_LABELS: tuple[tuple[Label, SemanticClass], ...] = (
    (Label(1, "background", (128, 128, 128)), SemanticClass.GROUND),
    (Label(2, "building", (255, 0, 0)), SemanticClass.BUILDING),
    (Label(3, "road", (255, 255, 255)), SemanticClass.ROAD),
    (Label(4, "tree", (0, 255, 0)), SemanticClass.VEGETATION),
    (Label(5, "car", (255, 255, 0)), SemanticClass.VEHICLE),
    (Label(6, "roof", (255, 128, 0)), SemanticClass.ROOF),
    (Label(7, "water", (0, 0, 255)), SemanticClass.WATER),
)
"""The annotator's label table (EISeg id, name, colour) and the mafs class each one draws."""

TRUE_VIEWS = "labels_true"


@dataclass(frozen=True)
class AnnotationSummary:
    folder: Path
    frames: tuple[str, ...]
    polygons: int


def _lut() -> NDArray[np.uint8]:
    """(256,) mafs class id -> annotator label id (0, unlabelled, for anything else)."""
    lut = np.zeros(256, dtype=np.uint8)
    for label, cls in ANNOTATOR_LABELS:
        lut[int(cls)] = label.id
    return lut


def _polygons(ids: NDArray[np.uint8]) -> list[tuple[int, list[float], float, list[float]]]:
    """(label id, flat polygon [x1, y1, ...], area, bbox) per outer contour, list order."""
    import cv2

    found = []
    for label, _cls in ANNOTATOR_LABELS:
        region = (ids == label.id).astype(np.uint8)
        if not region.any():
            continue
        contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            if len(contour) < 3:
                continue
            points = contour.reshape(-1, 2).astype(float)
            x, y, w, h = cv2.boundingRect(contour)
            area = float(cv2.contourArea(contour))
            found.append((label.id, points.reshape(-1).tolist(), area, [x, y, w, h]))
    return found


def write_eiseg_annotations(
    route_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    every: int = 1,
    max_frames: int | None = None,
) -> AnnotationSummary:
    """Write every ``every``-th frame of ``route_dir`` (at most ``max_frames``) with its
    EISeg annotation into the image folder ``out``; ``out/label/`` holds EISeg's files."""
    route = RouteDir.open(route_dir)
    truth_dir = route.route_path / TRUE_VIEWS
    if not truth_dir.is_dir():
        raise MissingFileError(truth_dir, "true views (a route written by mafs simulate)")
    out = Path(out)
    label_dir = out / "label"
    indices = list(range(0, len(route.frames), max(1, every)))[:max_frames]
    if not indices:
        raise DatasetError(f"{route.route_path / 'telemetry.csv'}: no frames to annotate")
    lut = _lut()
    colours = np.zeros((256, 3), dtype=np.uint8)
    for label, _cls in ANNOTATOR_LABELS:
        colours[label.id] = label.colour
    out.mkdir(parents=True, exist_ok=True)
    coco_images, coco_annotations = [], []
    names = []
    for image_id, index in enumerate(indices, start=1):
        frame = route.frame_path(index)
        truth_path = truth_dir / f"{frame.stem}.png"
        if not truth_path.is_file():
            raise MissingFileError(truth_path, f"true view of {frame.name}")
        ids = lut[read_label_png(truth_path)]
        height, width = ids.shape
        link_or_copy(frame, out / frame.name)
        atomic_write_image(label_dir / f"{frame.stem}.png", ids)
        atomic_write_image(label_dir / f"{frame.stem}_pseudo.png", colours[ids])
        coco_images.append(
            {
                "id": image_id,
                "width": width,
                "height": height,
                "file_name": frame.name,
                "license": "",
                "flickr_url": "",
                "coco_url": "",
                "date_captured": "",
            }
        )
        for label_id, polygon, area, bbox in _polygons(ids):
            coco_annotations.append(
                {
                    "id": len(coco_annotations) + 1,
                    "iscrowd": 0,
                    "image_id": image_id,
                    "category_id": label_id,
                    "segmentation": [polygon],
                    "area": area,
                    "bbox": bbox,
                }
            )
        names.append(frame.name)
    atomic_write_text(
        label_dir / "labels.txt",
        "".join(
            f"{label.id} {label.name} {label.colour[0]} {label.colour[1]} {label.colour[2]} \n"
            for label, _cls in ANNOTATOR_LABELS
        ),
    )
    atomic_write_json(
        label_dir / "annotations.json",
        {
            "categories": [
                {
                    "id": label.id,
                    "name": label.name,
                    "color": list(label.colour),
                    "supercategory": "",
                }
                for label, _cls in ANNOTATOR_LABELS
            ],
            "images": coco_images,
            "annotations": coco_annotations,
            "info": "",
            "licenses": [],
        },
    )
    return AnnotationSummary(out, tuple(names), len(coco_annotations))
