"""The folder layouts: every file and folder name of a route, a map and a run, defined once.

A route directory (see ``docs/dataset-format.md``), :class:`RouteLayout`::

    ROOT/map/                 a map folder (below)
    ROOT/route/               <frame>.jpg, telemetry.csv, gps.txt, camera.json,
                              labels/<stem>.png, labels_true/<stem>.png (simulated routes)
    ROOT/manifest.json        written last: a route without it is unfinished
    ROOT/simulation.json      simulated routes: the simulation's settings and status

A map folder, :class:`MapLayout`::

    map/                      map.json (georeference), detail.txt (the paper code's),
                              img.png (RGB), img.tif (GeoTIFF), label.png (semantic),
                              label.tif (GeoTIFF), label_preview.png (with a legend)

A run folder (what ``mafs localize`` writes, what ``mafs report`` reads), :class:`RunLayout`::

    OUT/                      trajectory.csv, trajectory.geojson|gpx|kml, scored.csv,
                              metrics.json, trajectory.png, error.png, particles.npz,
                              masks/, localize.yaml (a batch's record of a finished route)

``mafs extract``, ``mafs simulate`` and ``mafs segment`` write through :class:`RouteLayout`;
:class:`~mafs_tools.dataset.route.RouteDir` and ``mafs check`` read through it. Every
writer of ``map/`` (``mafs osm``, ``mafs tiles``, ``mafs simulate``, ``mafs segment``) names
its files through :class:`MapLayout`, whose :meth:`MapLayout.write` writes a map from
arrays; :class:`~mafs_tools.dataset.route.MapDir` reads it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera
from mafs_tools.dataset.atomic import atomic_write_image, link_or_copy
from mafs_tools.dataset.camera_json import write_camera_json
from mafs_tools.dataset.frames import FrameTable, write_gps_txt, write_telemetry_csv
from mafs_tools.dataset.labels import write_label_png
from mafs_tools.dataset.manifest import write_manifest
from mafs_tools.dataset.mapmeta import MapInfo, write_detail_txt, write_map_json
from mafs_tools.errors import DatasetError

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

MAP_JSON = "map.json"
"""The georeference and label schema of a map (``mafs_tools.dataset.mapmeta``)."""
DETAIL_TXT = "detail.txt"
"""The paper code's bounds and ``height_to_pix`` file, written beside ``map.json``."""
MAP_IMAGE = "img.png"
"""The RGB mosaic (or a stand-in rendered from the labels)."""
MAP_GEOTIFF = "img.tif"
"""The RGB mosaic as a georeferenced GeoTIFF (``mafs tiles``)."""
MAP_IMAGE_NAMES = (MAP_IMAGE, MAP_GEOTIFF, "img.tiff", "img.jpg")
"""The names an RGB mosaic may have, in the order a reader takes the first one there."""
LABEL_PNG = "label.png"
"""The semantic map: (H, W) uint8 class ids of the map's label schema."""
LABEL_TIF = "label.tif"
"""The semantic map as a georeferenced GeoTIFF (``mafs segment``)."""
LABEL_PREVIEW = "label_preview.png"
"""The semantic map in colour with a legend, for people."""
MAP_IMAGERY_FILES = (MAP_IMAGE, MAP_GEOTIFF, MAP_JSON, DETAIL_TXT)
"""The files ``mafs tiles`` writes from imagery."""
MAP_LABEL_FILES = (LABEL_PNG, LABEL_TIF, LABEL_PREVIEW)
"""The semantic files of a map (``mafs osm``, ``mafs segment``)."""

TRAJECTORY_CSV = "trajectory.csv"
"""The estimate of every frame of a run (``localization.trajectory``)."""
TRAJECTORY_GIS = ("trajectory.geojson", "trajectory.gpx", "trajectory.kml")
SCORED_CSV = "scored.csv"
"""Estimate, truth and error per frame (after the run, when the route has telemetry)."""
METRICS_JSON = "metrics.json"
TRAJECTORY_PNG = "trajectory.png"
ERROR_PNG = "error.png"
SNAPSHOT_FILE = "particles.npz"
"""Sampled particles per frame (``mafs localize --save-particles``), for ``mafs report``."""
MASKS_DIR = "masks"
"""The model's masks of sampled frames (``mafs localize --model``)."""
DONE_FILE = "localize.yaml"
"""Written last in each route's output of a batch: the route is done (skipped on a rerun)."""
ONLINE_JSON = "online.json"
"""A ``mafs run`` folder's counters and latency figures (``mafs_tools.online.session``)."""
TRAINING_LOG = "log.csv"
"""A ``mafs train`` run folder's per-epoch log (``training.trainer``), read by ``mafs report``."""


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
    def map(self) -> MapLayout:
        """The layout of ``map/``."""
        return MapLayout(self.map_dir)

    @property
    def simulation_json(self) -> Path:
        return self.root / SIMULATION_FILE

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


@dataclass(frozen=True)
class MapLayout:
    """Paths inside one map folder ``path`` (the ``map/`` of a route, or a map on its own)."""

    path: Path

    @classmethod
    def at(cls, path: str | os.PathLike[str]) -> MapLayout:
        return cls(Path(path))

    @property
    def map_json(self) -> Path:
        return self.path / MAP_JSON

    @property
    def detail_txt(self) -> Path:
        return self.path / DETAIL_TXT

    @property
    def image_png(self) -> Path:
        return self.path / MAP_IMAGE

    @property
    def image_tif(self) -> Path:
        return self.path / MAP_GEOTIFF

    @property
    def label_png(self) -> Path:
        return self.path / LABEL_PNG

    @property
    def label_tif(self) -> Path:
        return self.path / LABEL_TIF

    @property
    def label_preview(self) -> Path:
        return self.path / LABEL_PREVIEW

    @property
    def is_map(self) -> bool:
        """The folder holds a georeference (``map.json`` or the legacy ``detail.txt``)."""
        return self.map_json.is_file() or self.detail_txt.is_file()

    def image(self) -> Path | None:
        """The RGB mosaic there (the first of :data:`MAP_IMAGE_NAMES`), or None."""
        return next((self.path / n for n in MAP_IMAGE_NAMES if (self.path / n).is_file()), None)

    def write(
        self,
        info: MapInfo,
        image: NDArray[np.uint8] | None = None,
        labels: NDArray[np.uint8] | None = None,
    ) -> None:
        """Write the folder from arrays: ``img.png`` ((H, W, 3) uint8 RGB) and ``label.png``
        ((H, W) uint8 class ids) first, each of the georeference's size, then ``map.json``
        and the legacy ``detail.txt``."""
        g = info.georef
        for path, array in ((self.image_png, image), (self.label_png, labels)):
            if array is not None and array.shape[:2] != (g.height, g.width):
                raise DatasetError(
                    f"{path}: array of {array.shape[1]}x{array.shape[0]} for a "
                    f"{g.width}x{g.height} map"
                )
        if image is not None:
            atomic_write_image(self.image_png, image)
        if labels is not None:
            write_label_png(self.label_png, labels)
        write_map_json(self.map_json, info)
        write_detail_txt(self.detail_txt, g)


@dataclass(frozen=True)
class RunLayout:
    """Paths inside one run folder ``out`` (``mafs localize --out``, a bench run's folder)."""

    out: Path

    @classmethod
    def at(cls, out: str | os.PathLike[str]) -> RunLayout:
        return cls(Path(out))

    @property
    def trajectory_csv(self) -> Path:
        return self.out / TRAJECTORY_CSV

    @property
    def gis_files(self) -> tuple[Path, Path, Path]:
        """``trajectory.geojson``, ``trajectory.gpx``, ``trajectory.kml``."""
        geojson, gpx, kml = (self.out / name for name in TRAJECTORY_GIS)
        return geojson, gpx, kml

    @property
    def scored_csv(self) -> Path:
        return self.out / SCORED_CSV

    @property
    def metrics_json(self) -> Path:
        return self.out / METRICS_JSON

    @property
    def trajectory_png(self) -> Path:
        return self.out / TRAJECTORY_PNG

    @property
    def error_png(self) -> Path:
        return self.out / ERROR_PNG

    @property
    def snapshots(self) -> Path:
        return self.out / SNAPSHOT_FILE

    @property
    def masks_dir(self) -> Path:
        return self.out / MASKS_DIR

    @property
    def done_file(self) -> Path:
        return self.out / DONE_FILE

    @property
    def online_json(self) -> Path:
        return self.out / ONLINE_JSON


def label_path_for(folder: Path, frame: str) -> Path:
    """``folder/<stem of frame>.png``: where the mask of an image goes."""
    return folder / (Path(frame).stem + LABEL_SUFFIX)
