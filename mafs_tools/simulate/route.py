"""Write a simulated flight as a complete route directory.

Layout written (see ``docs/dataset-format.md``)::

    OUT/map/            label.png, map.json, detail.txt, img.png (copied or rendered)
    OUT/route/          <frame>.jpg, labels/<stem>.png (segmenter masks),
                        labels_true/<stem>.png (true view), telemetry.csv, gps.txt,
                        camera.json
    OUT/simulation.json every setting and the seed, plus the measured mask mIoU
    OUT/manifest.json   written last: a route without it is unfinished

Every random draw comes from one ``numpy.random.SeedSequence(seed)``; each frame has its
own child sequence, so a resumed run writes exactly what an uninterrupted one would.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera, camera_preset, frame_to_map_affine
from mafs_tools.classes import IGNORE_INDEX, UAV_SCHEMA, uav_to_sat_lut
from mafs_tools.dataset import FrameTable, MapDir, RouteDir, write_gps_txt, write_telemetry_csv
from mafs_tools.dataset.atomic import atomic_write_image, atomic_write_json, link_or_copy
from mafs_tools.dataset.camera_json import write_camera_json
from mafs_tools.dataset.guard import remove_stale_temp_files
from mafs_tools.dataset.labels import read_label_png, write_label_png
from mafs_tools.dataset.manifest import write_manifest
from mafs_tools.dataset.mapmeta import write_map_json
from mafs_tools.dataset.route import write_route_detail
from mafs_tools.errors import ConfigError, InputError
from mafs_tools.geo import local_offsets_m
from mafs_tools.simulate.disagreement import (
    Disagreement,
    confusion_matrix,
    mean_iou,
    odometry_columns,
    preset,
    segmentation_errors,
)
from mafs_tools.simulate.render import (
    MapImage,
    ViewPose,
    render_map_image,
    render_rgb,
    render_view,
    warp_layer,
)
from mafs_tools.simulate.trajectory import FlightPlan, Trajectory, plan_trajectory
from mafs_tools.simulate.world import build_world

MAP_IMAGE_AUTO_LIMIT_PX = 40_000_000
"""Maps without img.png get a rendered one automatically up to this many pixels."""
SIMULATION_FILE = "simulation.json"


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that determines a simulated route, with the seed."""

    plan: FlightPlan = field(default_factory=FlightPlan)
    preset: str = "paper"
    """The name of the preset ``disagreement`` started from (recorded in simulation.json)."""
    disagreement: Disagreement = field(default_factory=lambda: preset("paper").value)
    camera: Camera = field(default_factory=lambda: camera_preset("mavic3e-wide"))
    frame_width: int = 480
    frame_format: str = "jpg"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.frame_format not in ("jpg", "png"):
            raise ConfigError(f"frame format must be jpg or png, got {self.frame_format!r}")
        if not 16 <= self.frame_width <= 8192:
            raise ConfigError(f"frame width must be in 16..8192, got {self.frame_width}")

    @property
    def frame_size(self) -> tuple[int, int]:
        height = max(1, round(self.frame_width * self.camera.aspect))
        return self.frame_width, height

    def to_json(self) -> dict[str, Any]:
        plan = self.plan
        return {
            "seed": self.seed,
            "preset": self.preset,
            "disagreement": self.disagreement.to_json(),
            "plan": {
                "kind": plan.kind,
                "length_m": plan.length_m,
                "speed_mps": plan.speed_mps,
                "rate_hz": plan.rate_hz,
                "altitude_m": list(plan.altitude_range),
                "yaw_mode": plan.yaw_mode,
                "margin_m": plan.margin_m,
                "lane_spacing_m": plan.lane_spacing_m,
                "kidnap_frame": plan.kidnap_frame,
                "kidnap_m": plan.kidnap_m,
            },
            "camera": {
                "model": self.camera.model,
                "width": self.camera.width,
                "height": self.camera.height,
                "hfov_deg": self.camera.hfov_deg,
            },
            "frame_width": self.frame_width,
            "frame_format": self.frame_format,
        }


@dataclass(frozen=True)
class SimulationResult:
    route: RouteDir
    mask_miou: float
    """mIoU of the segmenter masks (labels/) against the true views (labels_true/)."""
    map_view_miou: float
    """mIoU of the true views against the map crop at the true pose (satellite schema)."""
    frames_written: int


def _seed_sequences(seed: int) -> list[np.random.SeedSequence]:
    """Independent streams: trajectory, world, sensors, per-frame parent, appearance."""
    return np.random.SeedSequence(seed).spawn(5)


def _copy_map(source: MapDir, target: Path, world_rgb: NDArray[np.uint8] | None) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in ("label.png", "detail.txt", "label_preview.png"):
        if (source.path / name).is_file():
            link_or_copy(source.path / name, target / name)
    info = source.info
    if source.image_path is not None:
        link_or_copy(source.image_path, target / source.image_path.name)
    else:
        if world_rgb is not None:
            atomic_write_image(target / "img.png", world_rgb)
        if (target / "img.png").is_file():
            info = replace(info, extra={**info.extra, "image_source": "rendered by mafs simulate"})
    write_map_json(target / "map.json", info)


def simulate_route(
    map_dir: str | Path,
    out: str | Path,
    config: SimulationConfig,
    track: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    map_image: bool | None = None,
    progress: bool = True,
    video_fps: float | None = None,
) -> SimulationResult:
    """Simulate a flight over ``map_dir`` into the route directory ``out``.

    ``map_image``: render ``img.png`` for maps that lack one (None: only for maps up to
    :data:`MAP_IMAGE_AUTO_LIMIT_PX`). Re-running with the same config resumes.
    """
    from tqdm import tqdm

    source = MapDir.open(map_dir)
    map_labels = source.read_labels()
    georef = source.georef
    out = Path(out)
    settings = config.disagreement
    spec = config.to_json()
    spec_path = out / SIMULATION_FILE
    if spec_path.is_file():
        try:
            previous = json.loads(spec_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(
                f"{spec_path}: not valid JSON ({exc}); delete {out} or choose another --out"
            ) from None
        if not isinstance(previous, dict) or previous.get("config") != spec:
            raise InputError(
                f"{out}: holds a different simulation; choose another --out or pass --force"
            )
    elif out.exists() and any(out.iterdir()):
        raise InputError(
            f"{out}: exists and is not a simulated route; choose another --out or pass --force"
        )

    remove_stale_temp_files(out)
    traj_seq, world_seq, sensor_seq, frames_seq, look_seq = _seed_sequences(config.seed)
    look = np.random.default_rng(look_seq)
    gain = 1.0 + 0.1 * settings.appearance_change * look.uniform(-1, 1, 3)
    texture_seed = 1 if settings.appearance_change > 0 else 0
    traj = plan_trajectory(config.plan, georef, np.random.default_rng(traj_seq), track)
    frame_seqs = frames_seq.spawn(len(traj))
    mpp = georef.meters_per_pixel
    world = build_world(map_labels, mpp, settings, np.random.default_rng(world_seq))
    atomic_write_json(spec_path, {"config": spec, "status": "incomplete"})

    wants_image = (
        map_image
        if map_image is not None
        else georef.width * georef.height <= MAP_IMAGE_AUTO_LIMIT_PX
    )
    rgb_map = None
    if source.image_path is None and wants_image and not (out / "map" / "img.png").is_file():
        rgb_map = render_map_image(map_labels, mpp)
    _copy_map(source, out / "map", rgb_map)
    del rgb_map
    map_rgb = MapImage(source.read_image()) if source.image_path is not None else None

    route = out / "route"
    camera = config.camera
    frame_size = config.frame_size
    names = [f"{i:06d}.{config.frame_format}" for i in range(len(traj))]
    mask_cm = np.zeros((7, 7), dtype=np.int64)
    map_cm = np.zeros((7, 7), dtype=np.int64)
    to_sat = uav_to_sat_lut()
    written = 0
    bar = tqdm(total=len(traj), desc="simulate", unit="frame", disable=not progress)
    for i, name in enumerate(names):
        stem = Path(name).stem
        frame_path = route / name
        mask_path = route / "labels" / f"{stem}.png"
        true_path = route / "labels_true" / f"{stem}.png"
        pose = ViewPose(
            float(traj.col[i]), float(traj.row[i]), float(traj.alt_m[i]), float(traj.yaw_deg[i])
        )
        affine = frame_to_map_affine(
            camera, *frame_size, pose.col, pose.row, pose.alt_m, pose.yaw_deg, mpp
        )
        if frame_path.is_file() and mask_path.is_file() and true_path.is_file():
            true_labels = read_label_png(true_path, UAV_SCHEMA)
            mask = read_label_png(mask_path, UAV_SCHEMA)
        else:
            rng = np.random.default_rng(frame_seqs[i])
            view = render_view(world, camera, frame_size, pose, mpp, settings.perspective)
            gsd = float(camera.footprint_m(pose.alt_m)[0]) / frame_size[0]
            mask = segmentation_errors(view.labels, pose.alt_m, gsd, settings, rng)
            blur = 0.5 * settings.blur_px_per_100m * pose.alt_m / 100.0
            rgb = render_rgb(view, affine, frame_size, mpp, blur, rng, map_rgb, texture_seed, gain)
            write_label_png(true_path, view.labels)
            write_label_png(mask_path, mask)
            atomic_write_image(frame_path, rgb, quality=92)
            true_labels = view.labels
            written += 1
        mask_cm += confusion_matrix(mask, true_labels)
        map_crop = warp_layer(map_labels, affine, frame_size, IGNORE_INDEX)
        map_cm += confusion_matrix(to_sat[map_crop], to_sat[true_labels])
        bar.update()
    bar.close()

    table = _frame_table(names, traj, georef, settings, np.random.default_rng(sensor_seq))
    write_camera_json(route / "camera.json", camera)
    write_gps_txt(route / "gps.txt", table)
    write_telemetry_csv(route / "telemetry.csv", table)
    result = {
        "config": spec,
        "status": "complete",
        "frames": len(names),
        "length_m": round(traj.length_m(georef), 1),
        "mask_miou": round(mean_iou(mask_cm), 4),
        "map_view_miou": round(mean_iou(map_cm), 4),
    }
    if video_fps:
        write_flight_video(
            out, world, traj, georef, camera, frame_size, settings, map_rgb, video_fps, progress
        )
    write_route_detail(out)
    atomic_write_json(spec_path, result)
    write_manifest(out)
    return SimulationResult(
        RouteDir.open(out), result["mask_miou"], result["map_view_miou"], written
    )


def _frame_table(
    names: list[str],
    traj: Trajectory,
    georef: Any,
    settings: Disagreement,
    rng: np.random.Generator,
) -> FrameTable:
    lon, lat = georef.pixel_to_lonlat(traj.col, traj.row)
    _east, _north = local_offsets_m(lon, lat, float(lon[0]), float(lat[0]))
    odom_lon, odom_lat = georef.pixel_to_lonlat(*traj.odometry_positions())
    odom_east, odom_north = local_offsets_m(odom_lon, odom_lat, float(lon[0]), float(lat[0]))
    odometry = odometry_columns(odom_east, odom_north, traj.alt_m, traj.yaw_deg, settings, rng)
    speed = np.hypot(np.gradient(odom_east, traj.time_s), np.gradient(odom_north, traj.time_s))
    extra: dict[str, Any] = {
        "speed_mps": speed,
        **odometry,
        "yaw_source": ["simulated"] * len(names),
    }
    return FrameTable.build(names, traj.time_s, lat, lon, traj.alt_m, traj.yaw_deg, extra)


def write_flight_video(
    out: Path,
    world: Any,
    traj: Trajectory,
    georef: Any,
    camera: Camera,
    frame_size: tuple[int, int],
    settings: Disagreement,
    map_rgb: MapImage | None,
    fps: float,
    progress: bool = True,
) -> Path:
    """``OUT/video/flight.mp4`` at ``fps`` along the trajectory (interpolated between its
    samples) and ``OUT/video/flight.srt`` in the DJI Mavic 3 format with gimbal yaw, so
    ``mafs extract`` can be run on a simulated flight. Returns the video path."""
    from tqdm import tqdm

    from mafs_tools.telemetry.srt import write_srt
    from mafs_tools.video import write_video

    mpp = georef.meters_per_pixel
    times = np.arange(0.0, float(traj.time_s[-1]) + 1e-9, 1.0 / fps)
    col = np.interp(times, traj.time_s, traj.col)
    row = np.interp(times, traj.time_s, traj.row)
    alt = np.interp(times, traj.time_s, traj.alt_m)
    yaw = np.mod(
        np.degrees(np.interp(times, traj.time_s, np.unwrap(np.radians(traj.yaw_deg)))), 360.0
    )
    rng = np.random.default_rng(0)
    even = (frame_size[0] // 2 * 2, frame_size[1] // 2 * 2)  # H.264 wants even sizes

    def frames() -> Any:
        for i in tqdm(range(len(times)), desc="video", unit="frame", disable=not progress):
            pose = ViewPose(float(col[i]), float(row[i]), float(alt[i]), float(yaw[i]))
            view = render_view(world, camera, even, pose, mpp, settings.perspective)
            affine = frame_to_map_affine(
                camera, *even, pose.col, pose.row, pose.alt_m, pose.yaw_deg, mpp
            )
            yield render_rgb(
                view, affine, even, mpp, 0.0, rng, map_rgb, 1 if settings.appearance_change else 0
            )

    video = write_video(out / "video" / "flight.mp4", frames(), fps)
    lon, lat = georef.pixel_to_lonlat(col, row)
    write_srt(out / "video" / "flight.srt", times, lat, lon, alt, gimbal_yaw_deg=yaw)
    return video
