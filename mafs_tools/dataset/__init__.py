"""Readers and writers for the on-disk dataset layout (``docs/dataset-format.md``)."""

from mafs_tools.dataset.camera_json import read_camera_json, write_camera_json
from mafs_tools.dataset.frames import (
    FrameTable,
    read_gps_txt,
    read_telemetry_csv,
    write_gps_txt,
    write_telemetry_csv,
)
from mafs_tools.dataset.labels import read_label_png, write_label_png
from mafs_tools.dataset.mapmeta import (
    MapInfo,
    read_detail_txt,
    read_map_json,
    write_detail_txt,
    write_map_json,
)
from mafs_tools.dataset.route import (
    MapDir,
    RouteDir,
    find_route_dirs,
    write_map_dir,
    write_route_detail,
)

__all__ = [
    "FrameTable",
    "MapDir",
    "MapInfo",
    "RouteDir",
    "find_route_dirs",
    "read_camera_json",
    "read_detail_txt",
    "read_gps_txt",
    "read_label_png",
    "read_map_json",
    "read_telemetry_csv",
    "write_camera_json",
    "write_detail_txt",
    "write_gps_txt",
    "write_label_png",
    "write_map_dir",
    "write_map_json",
    "write_route_detail",
    "write_telemetry_csv",
]
