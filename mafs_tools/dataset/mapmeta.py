"""``map/map.json`` (the georeference) and the legacy MAFS ``map/detail.txt``."""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mafs_tools.camera import Camera, camera_preset
from mafs_tools.classes import SAT_SCHEMA, SCHEMA_CLASSES
from mafs_tools.dataset.atomic import atomic_write_json, atomic_write_text
from mafs_tools.dataset.jsonfile import integer_field, json_fields, read_json_object
from mafs_tools.errors import DatasetError, GeoreferenceError, MissingFileError
from mafs_tools.geo import Bounds, MapGeoref


@dataclass(frozen=True)
class MapInfo:
    """Everything ``map.json`` says: the georeference plus descriptive fields.

    ``extra`` keeps fields this version does not know, so a round trip loses nothing.
    """

    georef: MapGeoref
    label_schema: str = SAT_SCHEMA
    attribution: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def meters_per_pixel(self) -> float:
        return self.georef.meters_per_pixel

    def to_json(self) -> dict[str, Any]:
        g = self.georef
        obj: dict[str, Any] = {
            "crs": g.crs,
            "width": g.width,
            "height": g.height,
            "bounds": g.bounds.as_dict(),
        }
        if g.zoom is not None:
            obj["zoom"] = g.zoom
        obj["meters_per_pixel"] = round(g.meters_per_pixel, 6)
        obj["label_schema"] = self.label_schema
        if self.attribution:
            obj["attribution"] = list(self.attribution)
        obj.update(self.extra)
        return obj

    @classmethod
    def from_json(cls, obj: Any, source: str = "map.json") -> MapInfo:
        if not isinstance(obj, dict):
            raise DatasetError(f"{source}: expected a JSON object")
        with json_fields(source):
            bounds_obj = obj["bounds"]
            bounds = Bounds(
                west=float(bounds_obj["west"]),
                south=float(bounds_obj["south"]),
                east=float(bounds_obj["east"]),
                north=float(bounds_obj["north"]),
            )
            width = integer_field(obj, "width", source)
            height = integer_field(obj, "height", source)
            zoom = integer_field(obj, "zoom", source) if obj.get("zoom") is not None else None
            georef = MapGeoref(width, height, bounds, obj.get("crs", "EPSG:3857"), zoom)
        schema = obj.get("label_schema", SAT_SCHEMA)
        if not isinstance(schema, str) or schema not in SCHEMA_CLASSES:
            known_schemas = ", ".join(SCHEMA_CLASSES)
            raise DatasetError(
                f"{source}: label_schema must be one of {known_schemas}, got {schema!r}"
            )
        stated_mpp = obj.get("meters_per_pixel")
        if stated_mpp is not None and (
            isinstance(stated_mpp, bool)
            or not isinstance(stated_mpp, (int, float))
            or not math.isfinite(stated_mpp)
        ):
            raise DatasetError(f"{source}: meters_per_pixel must be a number, got {stated_mpp!r}")
        if stated_mpp is not None and not math.isclose(
            float(stated_mpp), georef.meters_per_pixel, rel_tol=0.02
        ):
            raise DatasetError(
                f"{source}: meters_per_pixel {stated_mpp} disagrees with the bounds and size "
                f"({georef.meters_per_pixel:.4f} m/px)"
            )
        attribution = obj.get("attribution", [])
        if isinstance(attribution, str):
            attribution = [attribution]
        if not isinstance(attribution, list) or not all(isinstance(a, str) for a in attribution):
            raise DatasetError(
                f"{source}: attribution must be a string or a list of strings, got {attribution!r}"
            )
        known = {"crs", "width", "height", "bounds", "zoom", "meters_per_pixel", "label_schema"}
        known.add("attribution")
        extra = {k: v for k, v in obj.items() if k not in known}
        return cls(georef, schema, tuple(str(a) for a in attribution), extra)


def read_map_json(path: str | os.PathLike[str]) -> MapInfo:
    """Parse and validate ``map.json``."""
    return MapInfo.from_json(read_json_object(path, "map.json"), str(path))


def write_map_json(path: str | os.PathLike[str], info: MapInfo) -> Path:
    """Write ``map.json`` atomically."""
    return atomic_write_json(path, info.to_json())


# ----------------------------------------------------------------------------- detail.txt

_DETAIL_KEYS = ("longitude_min", "longitude_max", "latitude_min", "latitude_max")
_DETAIL_NUMBERS = (*_DETAIL_KEYS, "height_to_pix", "map_pixels_per_m")
_DETAIL_LINE = re.compile(r"^\s*([A-Za-z_]+)\s*[:=]?\s*(\S+)\s*$")

PAPER_DETAIL_KEYS = (*_DETAIL_KEYS, "height_to_pix", "jw_to_pix_x", "jw_to_pix_y", "bei")
"""The keys the paper's code looks for. It finds each as a *substring* of a line (the first
key a line contains wins), so no other line of a ``detail.txt`` may contain any of them."""

PAPER_CAM_VIEW = 2.0
"""The paper code's fixed factor: its map window is ``alt_m * cam_view * height_to_pix`` map
pixels on a side."""

ASSUMED_CAMERA_PRESET = "mavic3e-wide"
"""The camera a map without a route assumes for its paper-code ``height_to_pix``."""


def paper_height_to_pix(
    camera: Camera, frame_size: tuple[int, int], meters_per_pixel: float
) -> float:
    """The ``height_to_pix`` with which the paper's code compares like with like.

    That code compares the UAV mask's centre crop (side ``min(H, W) / sqrt(2)`` frame pixels)
    with a map window of side ``alt_m * cam_view * height_to_pix`` map pixels
    (``cam_view = 2``). A frame ``W`` pixels wide covers ``2 alt tan(hfov / 2)`` metres, so
    the two cover the same ground when ``height_to_pix = min(H, W) / (sqrt(2) W) *
    tan(hfov / 2) / meters_per_pixel`` (docs/dataset-format.md). ``frame_size`` is
    (width, height) of the frames in ``route/``; the altitude cancels out.
    """
    width, height = frame_size
    if width <= 0 or height <= 0:
        raise DatasetError(f"frame size must be positive, got {width}x{height}")
    if not meters_per_pixel > 0:
        raise DatasetError(f"map resolution must be positive, got {meters_per_pixel} m/px")
    half_fov = math.radians(camera.hfov_deg) / 2
    return min(width, height) / (math.sqrt(2) * width) * math.tan(half_fov) / meters_per_pixel


@dataclass(frozen=True)
class DetailTxt:
    """The legacy MAFS ``detail.txt``: lon/lat extent, the paper code's ``height_to_pix``
    (a window scale, see :func:`paper_height_to_pix`) and, when mafs wrote it,
    ``map_pixels_per_m`` (map pixels per ground metre)."""

    longitude_min: float
    longitude_max: float
    latitude_min: float
    latitude_max: float
    height_to_pix: float | None = None
    map_pixels_per_m: float | None = None
    other: dict[str, str] = field(default_factory=dict, compare=False)

    @property
    def bounds(self) -> Bounds:
        return Bounds(self.longitude_min, self.latitude_min, self.longitude_max, self.latitude_max)


def read_detail_txt(path: str | os.PathLike[str]) -> DetailTxt:
    """Parse a legacy ``detail.txt`` (``key value`` lines; ``:`` or ``=`` also accepted;
    ``#`` lines are comments). Only the extent is used as a georeference."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "detail.txt")
    values: dict[str, str] = {}
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not a UTF-8 text file") from None
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        match = _DETAIL_LINE.match(line)
        if not match:
            raise DatasetError(f"{path}:{number}: expected 'key value', got {line.strip()!r}")
        values[match.group(1)] = match.group(2)
    missing = [key for key in _DETAIL_KEYS if key not in values]
    if missing:
        raise DatasetError(f"{path}: missing {', '.join(missing)}")
    numbers: dict[str, float] = {}
    for key in _DETAIL_NUMBERS:
        if key in values:
            try:
                numbers[key] = float(values[key])
            except ValueError:
                raise DatasetError(f"{path}: {key} is not a number: {values[key]!r}") from None
    detail = DetailTxt(
        numbers["longitude_min"],
        numbers["longitude_max"],
        numbers["latitude_min"],
        numbers["latitude_max"],
        numbers.get("height_to_pix"),
        numbers.get("map_pixels_per_m"),
        {k: v for k, v in values.items() if k not in numbers},
    )
    try:
        detail.bounds  # noqa: B018 - validates the extent
    except GeoreferenceError as exc:
        raise DatasetError(f"{path}: {exc}") from None
    return detail


def write_detail_txt(
    path: str | os.PathLike[str],
    georef: MapGeoref,
    camera: Camera | None = None,
    frame_size: tuple[int, int] | None = None,
) -> Path:
    """Write a legacy ``detail.txt`` that the paper's code reads correctly.

    ``height_to_pix`` is :func:`paper_height_to_pix` for ``camera`` and ``frame_size``
    ((width, height) of the route's frames). Without them (a map with no route) it assumes
    the :data:`ASSUMED_CAMERA_PRESET` camera at its native size and a comment line says so.
    ``map_pixels_per_m`` keeps map pixels per ground metre; ``jw_to_pix_x``/``jw_to_pix_y``
    are the map width/height in pixels and ``bei`` (a scale factor the code ignores) is 1.
    The paper's eight lines come first, in its order; the lines after them contain none of
    :data:`PAPER_DETAIL_KEYS` (the paper's parser matches keys as substrings).
    """
    if camera is None:
        camera = camera_preset(ASSUMED_CAMERA_PRESET)
        frame_size = (camera.width, camera.height)
        note = (
            f"# line 5 assumes a camera: {camera.hfov_deg:g} deg horizontal field of view, "
            f"{camera.width}x{camera.height} frames (no route here); a route directory "
            "written by mafs has the value for its own camera.json and frames"
        )
    else:
        if frame_size is None:
            frame_size = (camera.width, camera.height)
        note = (
            f"# line 5 is for this route: {camera.hfov_deg:g} deg horizontal field of view, "
            f"{frame_size[0]}x{frame_size[1]} frames, the paper code's window rule"
        )
    b = georef.bounds
    lines = [
        f"longitude_min {b.west:.8f}",
        f"longitude_max {b.east:.8f}",
        f"latitude_min {b.south:.8f}",
        f"latitude_max {b.north:.8f}",
        f"height_to_pix {paper_height_to_pix(camera, frame_size, georef.meters_per_pixel):.6f}",
        f"jw_to_pix_x {georef.width}",
        f"jw_to_pix_y {georef.height}",
        "bei 1",
        f"map_pixels_per_m {1.0 / georef.meters_per_pixel:.6f}",
        note,
        "# map_pixels_per_m is map pixels per ground metre (the georeference is map.json)",
    ]
    return atomic_write_text(path, "\n".join(lines) + "\n")
