"""``route/camera.json``: the nadir camera model of a route."""

from __future__ import annotations

import json
import os
from pathlib import Path

from mafs_tools.camera import Camera
from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.errors import DatasetError, InputError, MissingFileError


def read_camera_json(path: str | os.PathLike[str]) -> Camera:
    """Parse and validate ``camera.json``."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "camera.json")
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    try:
        width, height = obj["width"], obj["height"]
        if not (isinstance(width, int) and isinstance(height, int)):
            raise DatasetError(f"{path}: width and height must be integers")
        return Camera(str(obj.get("model", "unknown")), width, height, float(obj["hfov_deg"]))
    except KeyError as missing:
        raise DatasetError(f"{path}: missing field {missing}") from None
    except (TypeError, ValueError, InputError) as exc:
        if isinstance(exc, DatasetError):
            raise
        raise DatasetError(f"{path}: {exc}") from None


def write_camera_json(path: str | os.PathLike[str], camera: Camera) -> Path:
    """Write ``camera.json`` atomically."""
    return atomic_write_json(
        path,
        {
            "model": camera.model,
            "width": camera.width,
            "height": camera.height,
            "hfov_deg": camera.hfov_deg,
        },
    )
