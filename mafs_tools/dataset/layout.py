"""The route-directory layout: every file and folder name, defined once, and its writer.

A route directory (see ``docs/dataset-format.md``)::

    ROOT/map/                 label.png, map.json, detail.txt, img.png
    ROOT/route/               <frame>.jpg, telemetry.csv, gps.txt, camera.json,
                              labels/<stem>.png, labels_true/<stem>.png (simulated routes)
    ROOT/manifest.json        written last: a route without it is unfinished

``mafs extract``, ``mafs simulate`` and ``mafs segment`` write through :class:`RouteLayout`;
:class:`~mafs_tools.dataset.route.RouteDir` and ``mafs check`` read through it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mafs_tools.camera import Camera
from mafs_tools.dataset.atomic import link_or_copy
from mafs_tools.dataset.camera_json import write_camera_json
from mafs_tools.dataset.frames import FrameTable, write_gps_txt, write_telemetry_csv
from mafs_tools.dataset.manifest import write_manifest

MAP_DIR = "map"
ROUTE_DIR = "route"
STAGING_SUFFIX = ".partial"
"""A route folder being written is ``route.partial/`` until it is complete."""
TELEMETRY_CSV = "telemetry.csv"
GPS_TXT = "gps.txt"
CAMERA_JSON = "camera.json"
LABELS_DIR = "labels"
"""Segmenter (or hand-made) masks of the frames, ``labels/<frame stem>.png``."""
LABELS_CONFUSION_FILE = "confusion.json"
"""``labels/confusion.json``: how well the segmenter that made ``labels/`` scores on
validation data (the model card's ``validation``: a confusion matrix and IoU scores), so
that ``mafs localize --masks`` can weigh its classes as ``--model`` does."""
TRUE_LABELS_DIR = "labels_true"
"""True views of simulated frames, ``labels_true/<frame stem>.png``."""
LABEL_SUFFIX = ".png"
SIMULATION_FILE = "simulation.json"
"""Written by ``mafs simulate`` beside ``route/`` with ``"status": "incomplete"`` until the
route is done (``mafs check`` reports such a route as interrupted)."""


@dataclass(frozen=True)
class RouteLayout:
    """Paths inside one route directory ``root``; ``staging`` names ``route.partial/``."""

    root: Path
    staging: bool = False

    @classmethod
    def at(cls, root: str | os.PathLike[str], staging: bool = False) -> RouteLayout:
        return cls(Path(root), staging)

    @property
    def map_dir(self) -> Path:
        return self.root / MAP_DIR

    @property
    def route_dir(self) -> Path:
        """``route/`` (or ``route.partial/`` while staging)."""
        return self.root / (ROUTE_DIR + STAGING_SUFFIX if self.staging else ROUTE_DIR)

    @property
    def final(self) -> RouteLayout:
        """The same directory once its route folder is complete."""
        return RouteLayout(self.root)

    @property
    def telemetry_csv(self) -> Path:
        return self.route_dir / TELEMETRY_CSV

    @property
    def gps_txt(self) -> Path:
        return self.route_dir / GPS_TXT

    @property
    def camera_json(self) -> Path:
        return self.route_dir / CAMERA_JSON

    @property
    def labels_dir(self) -> Path:
        return self.route_dir / LABELS_DIR

    @property
    def labels_confusion_json(self) -> Path:
        return self.labels_dir / LABELS_CONFUSION_FILE

    @property
    def true_labels_dir(self) -> Path:
        return self.route_dir / TRUE_LABELS_DIR

    def frame_path(self, frame: str) -> Path:
        """The image of ``frame`` (a file name such as ``000012.jpg``)."""
        return self.route_dir / frame

    def label_path(self, frame: str) -> Path:
        """``route/labels/<stem>.png`` of ``frame`` (may not exist)."""
        return label_path_for(self.labels_dir, frame)

    def true_label_path(self, frame: str) -> Path:
        """``route/labels_true/<stem>.png`` of ``frame`` (may not exist)."""
        return label_path_for(self.true_labels_dir, frame)

    def write_tables(self, table: FrameTable, camera: Camera) -> None:
        """Write ``camera.json``, the legacy ``gps.txt`` and ``telemetry.csv`` (last: the
        frame table is what makes the folder a route)."""
        write_camera_json(self.camera_json, camera)
        write_gps_txt(self.gps_txt, table)
        write_telemetry_csv(self.telemetry_csv, table)

    def link_map_files(self, source: Path) -> None:
        """Hard-link (or copy) every file of the map folder ``source`` into ``map/``."""
        self.map_dir.mkdir(parents=True, exist_ok=True)
        for item in source.iterdir():
            if item.is_file():
                link_or_copy(item, self.map_dir / item.name)

    def publish(self, before_manifest: Callable[[Path], object] | None = None) -> Path:
        """Rename ``route.partial/`` to ``route/`` when staging, call ``before_manifest``
        with the root (e.g. :func:`~mafs_tools.dataset.route.write_route_detail`), then
        write the manifest (last: a route without one is unfinished). Returns its path."""
        if self.staging:
            self.route_dir.rename(self.final.route_dir)
        if before_manifest is not None:
            before_manifest(self.root)
        return write_manifest(self.root)


def label_path_for(folder: Path, frame: str) -> Path:
    """``folder/<stem of frame>.png``: where the mask of an image goes."""
    return folder / (Path(frame).stem + LABEL_SUFFIX)
