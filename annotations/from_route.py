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
from mafs_tools.dataset.layout import RouteLayout
from mafs_tools.errors import DatasetError, MissingFileError


@dataclass(frozen=True)
class AnnotatorLabel:
    """One label of the stand-in annotator: EISeg id, name, RGB colour and the mafs class
    it draws."""

    id: int
    name: str
    colour: tuple[int, int, int]
    draws: SemanticClass

    @property
    def eiseg(self) -> Label:
        return Label(self.id, self.name, self.colour)


ANNOTATOR_LABELS: tuple[AnnotatorLabel, ...] = (
    AnnotatorLabel(1, "background", (128, 128, 128), SemanticClass.GROUND),
    AnnotatorLabel(2, "building", (255, 0, 0), SemanticClass.BUILDING),
    AnnotatorLabel(3, "road", (255, 255, 255), SemanticClass.ROAD),
    AnnotatorLabel(4, "tree", (0, 255, 0), SemanticClass.VEGETATION),
    AnnotatorLabel(5, "car", (255, 255, 0), SemanticClass.VEHICLE),
    AnnotatorLabel(6, "roof", (255, 128, 0), SemanticClass.ROOF),
    AnnotatorLabel(7, "water", (0, 0, 255), SemanticClass.WATER),
)
"""The annotator's label table (EISeg id, name, colour) and the mafs class each one draws."""


@dataclass(frozen=True)
class AnnotationSummary:
    folder: Path
    frames: tuple[str, ...]
    polygons: int


@dataclass(frozen=True)
class Polygon:
    """One outer contour of a label region (pixels)."""

    label_id: int
    points: list[float]
    """Flat ``[x1, y1, x2, y2, ...]``."""
    area: float
    bbox: tuple[int, int, int, int]
    """``(x, y, width, height)``."""


def _class_to_label() -> NDArray[np.uint8]:
    """(256,) mafs class id -> annotator label id (0, unlabelled, for anything else)."""
    lut = np.zeros(256, dtype=np.uint8)
    for label in ANNOTATOR_LABELS:
        lut[int(label.draws)] = label.id
    return lut


def _label_colours() -> NDArray[np.uint8]:
    """(256, 3) annotator label id -> RGB of EISeg's pseudo-colour image."""
    colours = np.zeros((256, 3), dtype=np.uint8)
    for label in ANNOTATOR_LABELS:
        colours[label.id] = label.colour
    return colours


def _polygons(ids: NDArray[np.uint8]) -> list[Polygon]:
    """Every outer contour of every label in ``ids`` (H, W), in label-table order."""
    import cv2

    found = []
    for label in ANNOTATOR_LABELS:
        region = (ids == label.id).astype(np.uint8)
        if not region.any():
            continue
        contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            if len(contour) < 3:
                continue
            x, y, w, h = cv2.boundingRect(contour)
            points = contour.reshape(-1).astype(float).tolist()
            found.append(Polygon(label.id, points, float(cv2.contourArea(contour)), (x, y, w, h)))
    return found


def _coco_image(image_id: int, name: str, width: int, height: int) -> dict[str, object]:
    return {
        "id": image_id,
        "width": width,
        "height": height,
        "file_name": name,
        "license": "",
        "flickr_url": "",
        "coco_url": "",
        "date_captured": "",
    }


def _coco_annotation(annotation_id: int, image_id: int, polygon: Polygon) -> dict[str, object]:
    return {
        "id": annotation_id,
        "iscrowd": 0,
        "image_id": image_id,
        "category_id": polygon.label_id,
        "segmentation": [polygon.points],
        "area": polygon.area,
        "bbox": list(polygon.bbox),
    }


def _write_label_files(
    label_dir: Path, images: list[dict[str, object]], annotations: list[dict[str, object]]
) -> None:
    """EISeg's ``labels.txt`` (with its trailing space) and the COCO ``annotations.json``."""
    atomic_write_text(
        label_dir / "labels.txt",
        "".join(
            f"{label.id} {label.name} {label.colour[0]} {label.colour[1]} {label.colour[2]} \n"
            for label in ANNOTATOR_LABELS
        ),
    )
    categories = [
        {"id": label.id, "name": label.name, "color": list(label.colour), "supercategory": ""}
        for label in ANNOTATOR_LABELS
    ]
    atomic_write_json(
        label_dir / "annotations.json",
        {
            "categories": categories,
            "images": images,
            "annotations": annotations,
            "info": "",
            "licenses": [],
        },
    )


def write_eiseg_annotations(
    route_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    every: int = 1,
    max_frames: int | None = None,
) -> AnnotationSummary:
    """Write every ``every``-th frame of ``route_dir`` (at most ``max_frames``) with its
    EISeg annotation into the image folder ``out``; ``out/label/`` holds EISeg's files."""
    route = RouteDir.open(route_dir)
    layout = RouteLayout.at(route.root)
    if not layout.true_labels_dir.is_dir():
        raise MissingFileError(
            layout.true_labels_dir, "true views (a route written by mafs simulate)"
        )
    out = Path(out)
    label_dir = out / "label"
    indices = list(range(0, len(route.frames), max(1, every)))[:max_frames]
    if not indices:
        raise DatasetError(f"{layout.telemetry_csv}: no frames to annotate")
    to_label, colours = _class_to_label(), _label_colours()
    out.mkdir(parents=True, exist_ok=True)
    images: list[dict[str, object]] = []
    annotations: list[dict[str, object]] = []
    for image_id, index in enumerate(indices, start=1):
        frame = route.frame_path(index)
        truth_path = layout.true_label_path(frame.name)
        if not truth_path.is_file():
            raise MissingFileError(truth_path, f"true view of {frame.name}")
        ids = to_label[read_label_png(truth_path)]
        link_or_copy(frame, out / frame.name)
        atomic_write_image(label_dir / f"{frame.stem}.png", ids)
        atomic_write_image(label_dir / f"{frame.stem}_pseudo.png", colours[ids])
        images.append(_coco_image(image_id, frame.name, ids.shape[1], ids.shape[0]))
        for polygon in _polygons(ids):
            annotations.append(_coco_annotation(len(annotations) + 1, image_id, polygon))
    _write_label_files(label_dir, images, annotations)
    names = tuple(route.frames.frame[i] for i in indices)
    return AnnotationSummary(out, names, len(annotations))
