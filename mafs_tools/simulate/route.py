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

from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.camera import Camera, camera_preset, frame_to_map_affine
from mafs_tools.classes import IGNORE_INDEX, NUM_CLASSES, UAV_SCHEMA, uav_to_sat_lut
from mafs_tools.config import Range, check_ranges
from mafs_tools.confusion import confusion_matrix, mean_iou
from mafs_tools.dataset import FrameTable, MapDir, RouteDir
from mafs_tools.dataset.atomic import atomic_write_image, link_or_copy
from mafs_tools.dataset.frames import KIDNAPPED_COLUMN
from mafs_tools.dataset.guard import remove_stale_temp_files
from mafs_tools.dataset.labels import read_label_png, write_label_png
from mafs_tools.dataset.layout import (
    DETAIL_TXT,
    LABEL_PNG,
    LABEL_PREVIEW,
    MapLayout,
    RouteLayout,
)
from mafs_tools.dataset.mapmeta import write_map_json
from mafs_tools.dataset.route import write_route_detail
from mafs_tools.dataset.simulation import (
    COMPLETE,
    SimulationRecord,
    read_simulation_record,
    write_simulation_record,
)
from mafs_tools.errors import ConfigError, DatasetError, InputError
from mafs_tools.geo import MapGeoref, local_offsets_m
from mafs_tools.simulate.disagreement import (
    Disagreement,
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
from mafs_tools.simulate.world import World, build_world

MAP_IMAGE_AUTO_LIMIT_PX = 40_000_000
"""Maps without img.png get a rendered one automatically up to this many pixels."""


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
    seed: Annotated[int, Range(0)] = 0
    """Seed of every random choice (numpy's generators take any integer >= 0)."""

    def __post_init__(self) -> None:
        check_ranges(self)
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


def _copy_map(source: MapDir, target: MapLayout, world_rgb: NDArray[np.uint8] | None) -> None:
    target.path.mkdir(parents=True, exist_ok=True)
    for name in (LABEL_PNG, DETAIL_TXT, LABEL_PREVIEW):
        if (source.path / name).is_file():
            link_or_copy(source.path / name, target.path / name)
    info = source.info
    if source.image_path is not None:
        link_or_copy(source.image_path, target.path / source.image_path.name)
    else:
        if world_rgb is not None:
            atomic_write_image(target.image_png, world_rgb)
        if target.image_png.is_file():
            info = replace(info, extra={**info.extra, "image_source": "rendered by mafs simulate"})
    write_map_json(target.map_json, info)


def _check_output(out: Path, spec: dict[str, Any]) -> None:
    """``out`` must be empty, or hold an unfinished run of the same simulation (resume)."""
    spec_path = RouteLayout(out).simulation_json
    if spec_path.is_file():
        try:
            previous = read_simulation_record(spec_path)
        except DatasetError as exc:
            raise InputError(f"{exc}; delete {out} or choose another --out") from None
        if previous.config != spec:
            raise InputError(
                f"{out}: holds a different simulation; choose another --out or pass --force"
            )
    elif out.exists() and any(out.iterdir()):
        raise InputError(
            f"{out}: exists and is not a simulated route; choose another --out or pass --force"
        )


def _prepare_map(
    source: MapDir, layout: RouteLayout, map_labels: NDArray[np.uint8], map_image: bool | None
) -> MapImage | None:
    """Copy the map into ``layout`` (rendering ``img.png`` when wanted and missing); returns
    the real RGB mosaic frames are sampled from, or None when frames are textured."""
    georef = source.georef
    wants_image = (
        map_image
        if map_image is not None
        else georef.width * georef.height <= MAP_IMAGE_AUTO_LIMIT_PX
    )
    rendered = None
    if source.image_path is None and wants_image and not layout.map.image_png.is_file():
        rendered = render_map_image(map_labels, georef.meters_per_pixel)
    _copy_map(source, layout.map, rendered)
    return MapImage(source.read_image()) if source.image_path is not None else None


@dataclass(frozen=True)
class _Scene:
    """Everything a frame is rendered from, besides its pose and random stream."""

    world: World
    map_labels: NDArray[np.uint8]
    map_rgb: MapImage | None
    camera: Camera
    frame_size: tuple[int, int]
    meters_per_pixel: float
    settings: Disagreement
    texture_seed: int
    gain: NDArray[np.float64]

    def affine(self, pose: ViewPose) -> NDArray[np.float64]:
        return frame_to_map_affine(
            self.camera, *self.frame_size, pose.col, pose.row, pose.alt_m, pose.yaw_deg,
            self.meters_per_pixel,
        )  # fmt: skip

    def render(
        self, pose: ViewPose, affine: NDArray[np.float64], rng: np.random.Generator
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]]:
        """(true view labels, segmenter mask, RGB frame) at ``pose``."""
        settings, size, mpp = self.settings, self.frame_size, self.meters_per_pixel
        view = render_view(self.world, self.camera, size, pose, mpp, settings.perspective)
        gsd = float(self.camera.footprint_m(pose.alt_m)[0]) / size[0]
        mask = segmentation_errors(view.labels, pose.alt_m, gsd, settings, rng)
        blur = 0.5 * settings.blur_px_per_100m * pose.alt_m / 100.0
        rgb = render_rgb(
            view, affine, size, mpp, blur, rng, self.map_rgb, self.texture_seed, self.gain
        )
        return view.labels, mask, rgb


def _simulate_frames(
    scene: _Scene,
    layout: RouteLayout,
    names: list[str],
    traj: Trajectory,
    frame_seqs: list[np.random.SeedSequence],
    progress: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Render (or, resuming, read back) every frame with its masks. Returns the confusion
    matrices mask vs true view and true view vs map (satellite schema), and how many
    frames were written."""
    from tqdm import tqdm

    mask_cm = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    map_cm = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    to_sat = uav_to_sat_lut()
    written = 0
    for i, name in enumerate(tqdm(names, desc="simulate", unit="frame", disable=not progress)):
        paths = (layout.frame_path(name), layout.label_path(name), layout.true_label_path(name))
        frame_path, mask_path, true_path = paths
        pose = ViewPose(
            float(traj.col[i]), float(traj.row[i]), float(traj.alt_m[i]), float(traj.yaw_deg[i])
        )
        affine = scene.affine(pose)
        if all(path.is_file() for path in paths):
            true_labels = read_label_png(true_path, UAV_SCHEMA)
            mask = read_label_png(mask_path, UAV_SCHEMA)
        else:
            true_labels, mask, rgb = scene.render(
                pose, affine, np.random.default_rng(frame_seqs[i])
            )
            write_label_png(true_path, true_labels)
            write_label_png(mask_path, mask)
            atomic_write_image(frame_path, rgb, quality=92)
            written += 1
        mask_cm += confusion_matrix(mask, true_labels)
        map_crop = warp_layer(scene.map_labels, affine, scene.frame_size, IGNORE_INDEX)
        map_cm += confusion_matrix(to_sat[map_crop], to_sat[true_labels])
    return mask_cm, map_cm, written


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
    source = MapDir.open(map_dir)
    map_labels = source.read_labels()
    georef = source.georef
    layout = RouteLayout.at(out)
    settings = config.disagreement
    spec = config.to_json()
    _check_output(layout.root, spec)
    remove_stale_temp_files(layout.root)
    traj_seq, world_seq, sensor_seq, frames_seq, look_seq = _seed_sequences(config.seed)
    look = np.random.default_rng(look_seq)
    traj = plan_trajectory(config.plan, georef, np.random.default_rng(traj_seq), track)
    mpp = georef.meters_per_pixel
    world = build_world(map_labels, mpp, settings, np.random.default_rng(world_seq))
    write_simulation_record(layout.simulation_json, SimulationRecord(spec))
    scene = _Scene(
        world=world,
        map_labels=map_labels,
        map_rgb=_prepare_map(source, layout, map_labels, map_image),
        camera=config.camera,
        frame_size=config.frame_size,
        meters_per_pixel=mpp,
        settings=settings,
        texture_seed=1 if settings.appearance_change > 0 else 0,
        gain=1.0 + 0.1 * settings.appearance_change * look.uniform(-1, 1, 3),
    )
    names = [f"{i:06d}.{config.frame_format}" for i in range(len(traj))]
    mask_cm, map_cm, written = _simulate_frames(
        scene, layout, names, traj, frames_seq.spawn(len(traj)), progress
    )
    table = _frame_table(names, traj, georef, settings, np.random.default_rng(sensor_seq))
    layout.write_tables(table, config.camera)
    mask_miou, map_view_miou = round(mean_iou(mask_cm), 4), round(mean_iou(map_cm), 4)
    if video_fps:
        write_flight_video(
            layout.root, world, traj, georef, config.camera, config.frame_size, settings,
            scene.map_rgb, video_fps, progress,
        )  # fmt: skip
    summary = {
        "frames": len(names),
        "length_m": round(traj.length_m(georef), 1),
        "mask_miou": mask_miou,
        "map_view_miou": map_view_miou,
    }
    write_simulation_record(layout.simulation_json, SimulationRecord(spec, COMPLETE, summary))
    layout.publish(write_route_detail)
    return SimulationResult(RouteDir.open(layout.root), mask_miou, map_view_miou, written)


def _frame_table(
    names: list[str],
    traj: Trajectory,
    georef: MapGeoref,
    settings: Disagreement,
    rng: np.random.Generator,
) -> FrameTable:
    lon, lat = georef.pixel_to_lonlat(traj.col, traj.row)
    odom_lon, odom_lat = georef.pixel_to_lonlat(*traj.odometry_positions())
    odom_east, odom_north = local_offsets_m(
        lon=odom_lon, lat=odom_lat, lon0=float(lon[0]), lat0=float(lat[0])
    )
    odometry = odometry_columns(odom_east, odom_north, traj.alt_m, traj.yaw_deg, settings, rng)
    speed = np.hypot(np.gradient(odom_east, traj.time_s), np.gradient(odom_north, traj.time_s))
    extra: dict[str, Any] = {
        "speed_mps": speed,
        **odometry,
        "yaw_source": ["simulated"] * len(names),
    }
    if traj.jump is not None:  # the deliberate teleport is marked, so check accepts it
        extra[KIDNAPPED_COLUMN] = np.arange(len(names)) == traj.jump[0]
    return FrameTable.build(
        frame=names,
        time_s=traj.time_s,
        lat=lat,
        lon=lon,
        alt_m=traj.alt_m,
        yaw_deg=traj.yaw_deg,
        extra=extra,
    )


def write_flight_video(
    out: Path,
    world: World,
    traj: Trajectory,
    georef: MapGeoref,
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

    def frames() -> Iterator[NDArray[np.uint8]]:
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
