"""``route/camera.json``: the nadir camera model of a route."""

from __future__ import annotations

import os
from pathlib import Path

from mafs_tools.camera import Camera
from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.dataset.jsonfile import integer_field, json_fields, read_json_object


def read_camera_json(path: str | os.PathLike[str]) -> Camera:
    """Parse and validate ``camera.json``."""
    obj = read_json_object(path, "camera.json")
    with json_fields(path):
        return Camera(
            str(obj.get("model", "unknown")),
            integer_field(obj, "width", path),
            integer_field(obj, "height", path),
            float(obj["hfov_deg"]),
        )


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
