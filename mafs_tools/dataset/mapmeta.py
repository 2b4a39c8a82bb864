"""``map/map.json`` (the georeference) and the legacy MAFS ``map/detail.txt``."""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mafs_tools.classes import SAT_SCHEMA, SCHEMA_CLASSES
from mafs_tools.dataset.atomic import atomic_write_json, atomic_write_text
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
        try:
            bounds_obj = obj["bounds"]
            bounds = Bounds(
                float(bounds_obj["west"]),
                float(bounds_obj["south"]),
                float(bounds_obj["east"]),
                float(bounds_obj["north"]),
            )
            width, height = obj["width"], obj["height"]
            if not (isinstance(width, int) and isinstance(height, int)):
                raise DatasetError(f"{source}: width and height must be integers")
            zoom = obj.get("zoom")
            if zoom is not None and not isinstance(zoom, int):
                raise DatasetError(f"{source}: zoom must be an integer")
            georef = MapGeoref(width, height, bounds, obj.get("crs", "EPSG:3857"), zoom)
        except KeyError as missing:
            raise DatasetError(f"{source}: missing field {missing}") from None
        except (TypeError, ValueError, GeoreferenceError) as exc:
            raise DatasetError(f"{source}: {exc}") from None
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
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "map.json")
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    return MapInfo.from_json(obj, str(path))


def write_map_json(path: str | os.PathLike[str], info: MapInfo) -> Path:
    """Write ``map.json`` atomically."""
    return atomic_write_json(path, info.to_json())


# ----------------------------------------------------------------------------- detail.txt

_DETAIL_KEYS = ("longitude_min", "longitude_max", "latitude_min", "latitude_max")
_DETAIL_LINE = re.compile(r"^\s*([A-Za-z_]+)\s*[:=]?\s*(\S+)\s*$")


@dataclass(frozen=True)
class DetailTxt:
    """The legacy MAFS ``detail.txt``: lon/lat extent and ``height_to_pix`` (px per metre)."""

    longitude_min: float
    longitude_max: float
    latitude_min: float
    latitude_max: float
    height_to_pix: float | None = None
    other: dict[str, str] = field(default_factory=dict, compare=False)

    @property
    def bounds(self) -> Bounds:
        return Bounds(self.longitude_min, self.latitude_min, self.longitude_max, self.latitude_max)


def read_detail_txt(path: str | os.PathLike[str]) -> DetailTxt:
    """Parse a legacy ``detail.txt`` (``key value`` lines; ``:`` or ``=`` also accepted)."""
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
    for key in (*_DETAIL_KEYS, "height_to_pix"):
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
        {k: v for k, v in values.items() if k not in numbers},
    )
    try:
        detail.bounds  # noqa: B018 - validates the extent
    except GeoreferenceError as exc:
        raise DatasetError(f"{path}: {exc}") from None
    return detail


def write_detail_txt(path: str | os.PathLike[str], georef: MapGeoref) -> Path:
    """Write a legacy ``detail.txt`` for a map, as the MAFS reference code reads it.

    ``height_to_pix`` is map pixels per ground metre; ``jw_to_pix_x``/``jw_to_pix_y`` are
    written as the map width/height in pixels and ``bei`` (a scale factor) as 1.
    """
    b = georef.bounds
    lines = [
        f"longitude_min {b.west:.8f}",
        f"longitude_max {b.east:.8f}",
        f"latitude_min {b.south:.8f}",
        f"latitude_max {b.north:.8f}",
        f"height_to_pix {1.0 / georef.meters_per_pixel:.6f}",
        f"jw_to_pix_x {georef.width}",
        f"jw_to_pix_y {georef.height}",
        "bei 1",
    ]
    return atomic_write_text(path, "\n".join(lines) + "\n")
