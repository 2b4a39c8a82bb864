"""Route and map directories: the objects every tool takes instead of paths.

A *route directory* holds ``map/`` and ``route/`` (see ``docs/dataset-format.md``).
Opening one parses and validates its metadata once; pixels are read on demand.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera
from mafs_tools.classes import UAV_SCHEMA
from mafs_tools.dataset.camera_json import read_camera_json
from mafs_tools.dataset.frames import FrameTable, is_bare_name, read_gps_txt, read_telemetry_csv
from mafs_tools.dataset.labels import decode_image, image_size, read_label_png
from mafs_tools.dataset.layout import MapLayout, RouteLayout
from mafs_tools.dataset.mapmeta import MapInfo, read_detail_txt, read_map_json, write_detail_txt
from mafs_tools.errors import DatasetError, MissingFileError
from mafs_tools.geo import MapGeoref

FRAME_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True)
class MapDir:
    """A ``map/`` folder: georeference, RGB mosaic and semantic labels."""

    path: Path
    info: MapInfo
    legacy: bool = False
    """True when the georeference came from ``detail.txt`` (no ``map.json``)."""

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> MapDir:
        layout = MapLayout.at(path)
        path = layout.path
        if not path.is_dir():
            raise MissingFileError(path, "map directory")
        if layout.map_json.is_file():
            return cls(path, read_map_json(layout.map_json))
        if layout.detail_txt.is_file():
            detail = read_detail_txt(layout.detail_txt)
            raster = layout.image() or (layout.label_png if layout.label_png.is_file() else None)
            if raster is None:
                raise DatasetError(
                    f"{path}: detail.txt but no img.png or label.png to size the map"
                )
            width, height = image_size(raster)
            georef = MapGeoref(width, height, detail.bounds, crs="EPSG:4326")
            return cls(path, MapInfo(georef), legacy=True)
        raise MissingFileError(layout.map_json, "map.json (or legacy detail.txt)")

    @property
    def layout(self) -> MapLayout:
        return MapLayout(self.path)

    @property
    def georef(self) -> MapGeoref:
        return self.info.georef

    @property
    def image_path(self) -> Path | None:
        """The RGB mosaic (the first of :data:`~mafs_tools.dataset.layout.MAP_IMAGE_NAMES`
        there), or None."""
        return self.layout.image()

    @property
    def label_path(self) -> Path | None:
        path = self.layout.label_png
        return path if path.is_file() else None

    def read_labels(self) -> NDArray[np.uint8]:
        """(H, W) uint8 class ids of ``label.png``, checked against the map size and schema."""
        if self.label_path is None:
            raise MissingFileError(
                self.layout.label_png, "semantic map label.png (run 'mafs osm' or 'mafs segment')"
            )
        labels = read_label_png(self.label_path, self.info.label_schema)
        self._check_size(self.label_path, labels)
        return labels

    def read_image(self) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB mosaic."""
        return self.read_image_and_coverage()[0]

    def read_image_and_coverage(self) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        """(H, W, 3) uint8 RGB mosaic and (H, W) bool: where it holds imagery.

        With an alpha channel, where alpha > 0. Without one, pixels that are 0 in every
        channel are no data: what ``mafs tiles`` writes outside an orthophoto's footprint
        and what most orthophotos declare as nodata. Blobs of up to 2 x 2 such pixels
        inside imagery (a black speck) count as imagery.
        """
        import cv2

        if self.image_path is None:
            raise MissingFileError(self.layout.image_png, "satellite image img.png")
        image = decode_image(self.image_path)
        if image.ndim == 2:
            image = image[..., None]
        if image.shape[2] == 4:
            covered = image[..., 3] > 0
        else:
            black = (image.max(axis=2) == 0).astype(np.uint8)
            blobs = cv2.morphologyEx(black, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            covered = blobs == 0
        rgb = image[..., :3] if image.shape[2] >= 3 else np.repeat(image[..., :1], 3, axis=2)
        rgb = np.ascontiguousarray(rgb)
        self._check_size(self.image_path, rgb)
        return rgb, covered

    def _check_size(self, path: Path, array: NDArray[np.generic]) -> None:
        g = self.georef
        if array.shape[:2] != (g.height, g.width):
            raise DatasetError(
                f"{path}: size {array.shape[1]}x{array.shape[0]} does not match the georeference "
                f"{g.width}x{g.height}"
            )


def write_map_dir(
    path: str | os.PathLike[str],
    info: MapInfo,
    image: NDArray[np.uint8] | None = None,
    labels: NDArray[np.uint8] | None = None,
) -> MapDir:
    """Write a ``map/`` folder from arrays (:meth:`MapLayout.write`: rasters first, then
    ``map.json`` and the legacy ``detail.txt``) and return it opened."""
    layout = MapLayout.at(path)
    layout.write(info, image, labels)
    return MapDir(layout.path, info)


@dataclass(frozen=True)
class RouteDir:
    """A route directory: its map, its frame table and its camera."""

    root: Path
    map: MapDir
    frames: FrameTable
    camera: Camera | None

    @classmethod
    def open(cls, root: str | os.PathLike[str]) -> RouteDir:
        layout = RouteLayout.at(root)
        if not layout.map_dir.is_dir() or not layout.route_dir.is_dir():
            raise DatasetError(f"{layout.root}: not a route directory (needs map/ and route/)")
        map_dir = MapDir.open(layout.map_dir)
        if layout.telemetry_csv.is_file():
            frames = read_telemetry_csv(layout.telemetry_csv)
        elif layout.gps_txt.is_file():
            frames = read_gps_txt(layout.gps_txt)
        else:
            raise MissingFileError(layout.telemetry_csv, "telemetry.csv (or legacy gps.txt)")
        camera = read_camera_json(layout.camera_json) if layout.camera_json.is_file() else None
        return cls(layout.root, map_dir, frames, camera)

    @property
    def layout(self) -> RouteLayout:
        return RouteLayout(self.root)

    @property
    def route_path(self) -> Path:
        return self.layout.route_dir

    def frame_path(self, index: int) -> Path:
        """``route/<frame>``; a name that would leave ``route/`` is refused."""
        name = self.frames.frame[index]
        if not is_bare_name(name):
            raise DatasetError(
                f"{self.route_path}: frame name {name!r} is not a bare file name inside route/"
            )
        return self.layout.frame_path(name)

    def label_path(self, index: int) -> Path:
        """``route/labels/<stem>.png`` of frame ``index`` (may not exist)."""
        return self.layout.label_path(self.frame_path(index).name)

    def read_frame(self, index: int) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB frame."""
        image = decode_image(self.frame_path(index))
        return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]

    def read_frame_labels(self, index: int) -> NDArray[np.uint8]:
        """(H, W) uint8 UAV class ids of frame ``index``."""
        path = self.label_path(index)
        if not path.is_file():
            raise MissingFileError(path, "frame label (route/labels/<stem>.png)")
        return read_label_png(path, UAV_SCHEMA)


def write_route_detail(root: str | os.PathLike[str]) -> Path:
    """(Re)write ``ROOT/map/detail.txt`` for the route in ``ROOT``: the paper code's
    ``height_to_pix`` from ``route/camera.json`` and the size of the first frame listed in
    the telemetry (see :func:`~mafs_tools.dataset.mapmeta.paper_height_to_pix`).

    Every writer of a route directory (``mafs simulate``, ``mafs extract``, ``mafs tiles
    --route``) calls this once ``map/`` and ``route/`` (frames, telemetry, camera.json) are
    in place, before the manifest. The file is replaced atomically, so a ``detail.txt``
    hard-linked from a source map is never modified. Returns the path written.
    """
    route = RouteDir.open(root)
    if route.camera is None:
        raise MissingFileError(route.layout.camera_json, "camera.json (for detail.txt)")
    if len(route.frames) == 0:
        raise DatasetError(f"{route.route_path}: no frames to size detail.txt's height_to_pix")
    frame_size = image_size(route.frame_path(0))
    return write_detail_txt(route.map.layout.detail_txt, route.map.georef, route.camera, frame_size)


def is_route_dir(path: Path) -> bool:
    """A folder with ``route/`` (its ``map/`` may be added later)."""
    return RouteLayout(path).route_dir.is_dir()


def find_route_dirs(path: str | os.PathLike[str]) -> list[Path]:
    """``path`` itself when it is a route directory, else every route directory below it."""
    path = Path(path)
    if is_route_dir(path):
        return [path]
    return sorted(p for p in path.rglob("*") if p.is_dir() and is_route_dir(p))
