"""``mafs simulate``: a synthetic flight over a semantic map."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from mafs_tools.cli.limits import max_memory_option
from mafs_tools.cli.options import (
    echo_json,
    json_option,
    options_object,
    out_option,
    verbosity_options,
)
from mafs_tools.cli.settings import settings_options, show
from mafs_tools.configs import config_names

FRAME_STATE_BYTES = 512
"""Memory per frame of the flight, bytes: trajectory, odometry and telemetry columns."""
WORLD_BYTES_PER_PIXEL = 24
"""Memory per map pixel, bytes: the label layers of the simulated world and its RGB map."""
DISK_BYTES_PER_PIXEL = 2.0
"""Disk per frame pixel, bytes (upper bound): the JPEG/PNG frame and two label PNGs."""
if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from mafs_tools.simulate.disagreement import Disagreement
    from mafs_tools.simulate.route import SimulationConfig, SimulationResult
    from mafs_tools.simulate.trajectory import PathKind, YawMode


def _parse_altitude(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    try:
        if "-" in value.strip("-"):
            low, high = (float(v) for v in value.split("-"))
            if not 0 < low <= high:
                raise ValueError
            return (low, high)
        height = float(value)
        if height <= 0:
            raise ValueError
        return height
    except ValueError:
        raise click.BadParameter(
            f"expected a height like 200 or a range like 150-500, got {value!r}"
        ) from None


@click.command()
@click.argument("map_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@out_option("Route directory to write.")
@click.option(
    "--preset",
    type=click.Choice(config_names("presets")),
    default="paper",
    show_default=True,
    help="Map/view disagreement preset (mafs_tools/configs/presets/PRESET.yaml).",
)
@settings_options("disagreement setting, e.g. --set confusion_share=0.2")
@click.option(
    "--seed",
    type=click.IntRange(0),
    default=0,
    show_default=True,
    help="Seed of every random choice (same seed, same route).",
)
@click.option(
    "--path",
    "kind",
    type=click.Choice(["smooth", "lawnmower", "track"]),
    default="smooth",
    show_default=True,
    help="Flight path: a smooth random curve, a lawnmower survey, or a recorded --track.",
)
@click.option(
    "--track",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="telemetry.csv or DJI .SRT of a recorded flight, for --path track.",
)
@click.option(
    "--length",
    "length_m",
    type=click.FloatRange(min=1),
    default=4000.0,
    show_default=True,
    help="Path length, metres.",
)
@click.option(
    "--speed",
    "speed_mps",
    type=click.FloatRange(min=0.1),
    default=10.0,
    show_default=True,
    help="Ground speed, m/s.",
)
@click.option(
    "--rate",
    "rate_hz",
    type=click.FloatRange(min=0.01),
    default=1.0,
    show_default=True,
    help="Frames per second.",
)
@click.option(
    "--altitude",
    default="200",
    callback=_parse_altitude,
    show_default=True,
    help="Height above ground in metres, or a LOW-HIGH range.",
)
@click.option(
    "--yaw",
    "yaw_mode",
    type=click.Choice(["track", "independent"]),
    default="track",
    show_default=True,
    help="Camera yaw: along the flight direction, or turning on its own.",
)
@click.option(
    "--margin",
    "margin_m",
    type=click.FloatRange(min=0),
    default=60.0,
    show_default=True,
    help="Distance kept from the map edge, metres.",
)
@click.option(
    "--camera", "camera_name", default="mavic3e-wide", show_default=True, help="Camera preset."
)
@click.option(
    "--frame-width",
    type=click.IntRange(16, 8192),
    default=480,
    show_default=True,
    help="Width of the written frames, px.",
)
@click.option(
    "--format",
    "frame_format",
    type=click.Choice(["jpg", "png"]),
    default="jpg",
    show_default=True,
    help="Image format of the frames.",
)
@click.option(
    "--map-image/--no-map-image",
    default=None,
    help="Render map/img.png when the map has none (default: for maps up to 40 Mpx).",
)
@click.option(
    "--kidnap-frame",
    type=click.IntRange(1),
    help="Kidnapped UAV: the true path jumps at this frame (odometry does not see it).",
)
@click.option(
    "--kidnap-distance",
    "kidnap_m",
    type=click.FloatRange(min=0),
    default=500.0,
    show_default=True,
    help="Length of the kidnapping jump, metres.",
)
@click.option(
    "--video",
    "video_fps",
    type=click.FloatRange(min=1),
    help="Also write OUT/video/flight.mp4 at this frame rate, with a DJI-style flight.srt.",
)
@click.option(
    "--force",
    is_flag=True,
    help="Replace an earlier simulation in OUT (only the files its manifest lists are deleted).",
)
@json_option
@verbosity_options
@max_memory_option
def simulate(**params: Any) -> None:
    """Simulate a flight over MAP_DIR and write it as a route directory.

    Frames, segmenter masks (labels/), true views (labels_true/), telemetry with noisy
    odometry, and the camera model; reproducible from --seed. Rerunning the same command
    resumes an interrupted simulation.

    \b
    Example:
      mafs simulate helsinki/map --out helsinki/200m --preset paper --seed 0
      mafs simulate helsinki/map --out flight --length 2000 --rate 0.2 --video 1
    """
    run_simulate(options_object(SimulateArgs, params))


@dataclass(frozen=True)
class SimulateArgs:
    """Every option of ``mafs simulate``, as click parsed them."""

    map_dir: Path
    out: Path
    preset: str
    overrides: tuple[str, ...]
    show_config: bool
    seed: int
    kind: PathKind
    track: Path | None
    length_m: float
    speed_mps: float
    rate_hz: float
    altitude: float | tuple[float, float]
    yaw_mode: YawMode
    margin_m: float
    camera_name: str
    frame_width: int
    frame_format: str
    map_image: bool | None
    kidnap_frame: int | None
    kidnap_m: float
    video_fps: float | None
    force: bool
    as_json: bool
    quiet: bool
    max_memory: int | None


def run_simulate(args: SimulateArgs) -> None:
    """Check the inputs, simulate the flight and print its summary (see :func:`simulate`)."""
    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.simulate.disagreement import preset as load_preset
    from mafs_tools.simulate.route import simulate_route

    disagreement = load_preset(args.preset, args.overrides)
    if args.show_config:
        show(disagreement)
        return
    check_output_apart(args.out, [args.map_dir, args.track])
    if args.kind == "track" and args.track is None:
        raise click.BadParameter("--path track needs --track FILE", param_hint="--track")
    recorded = _recorded_track(args.track) if args.track is not None else None
    config = _simulation_config(args, disagreement.value, recorded)
    _check_resources(
        config.plan, args.map_dir, args.out, args.frame_width, args.camera_name, args.max_memory
    )
    with output_lock(args.out):
        if args.force:
            _force(args.out, config)
        result = simulate_route(
            args.map_dir,
            args.out,
            config,
            track=recorded,
            map_image=args.map_image,
            progress=not args.quiet,
            video_fps=args.video_fps,
        )
    _report(args, result)


def _simulation_config(
    args: SimulateArgs, disagreement: Disagreement, recorded: Any
) -> SimulationConfig:
    from mafs_tools.camera import camera_preset
    from mafs_tools.simulate.route import SimulationConfig
    from mafs_tools.simulate.trajectory import FlightPlan

    plan = FlightPlan(
        kind=args.kind,
        length_m=args.length_m if recorded is None else _track_length(recorded),
        speed_mps=args.speed_mps,
        rate_hz=args.rate_hz,
        altitude_m=args.altitude,
        yaw_mode=args.yaw_mode,
        margin_m=args.margin_m,
        kidnap_frame=args.kidnap_frame,
        kidnap_m=args.kidnap_m,
    )
    return SimulationConfig(
        plan=plan,
        preset=args.preset,
        disagreement=disagreement,
        camera=camera_preset(args.camera_name),
        frame_width=args.frame_width,
        frame_format=args.frame_format,
        seed=args.seed,
    )


def _report(args: SimulateArgs, result: SimulationResult) -> None:
    """One summary line, or one JSON object with ``--json``."""
    frames = len(result.route.frames)
    if args.as_json:
        summary = {
            "out": str(args.out),
            "frames": frames,
            "preset": args.preset,
            "seed": args.seed,
            "mask_miou": round(result.mask_miou, 4),
            "map_view_miou": round(result.map_view_miou, 4),
        }
        echo_json(summary)
        return
    click.echo(
        f"wrote {args.out}: {frames} frames, preset {args.preset}, seed {args.seed}; "
        f"mask mIoU vs true view {result.mask_miou:.3f}, "
        f"true view vs map {result.map_view_miou:.3f}"
    )


def _check_resources(
    plan: Any, map_dir: Path, out: Path, frame_width: int, camera: str, max_memory: int | None
) -> None:
    """Refuse a flight whose frames would not fit in memory or on the disk."""
    from mafs_tools.camera import camera_preset
    from mafs_tools.dataset import MapDir
    from mafs_tools.resources import check_disk, check_memory

    frames = plan.frames
    georef = MapDir.open(map_dir).georef
    what = f"a flight of {frames:.3g} frames (--length {plan.length_m:g})"
    memory = (
        frames * FRAME_STATE_BYTES + float(georef.width) * georef.height * WORLD_BYTES_PER_PIXEL
    )
    check_memory(memory, max_memory, what)
    height = frame_width * camera_preset(camera).aspect
    check_disk(frames * frame_width * height * DISK_BYTES_PER_PIXEL, out, what)


def _force(out: Path, config: Any) -> None:
    """``--force``: remove the earlier simulation in ``out`` (its manifest's files only).

    An unfinished earlier run with the same settings is resumed, not deleted; one with
    other settings has no manifest yet, so nothing is deleted and the run is refused."""
    from mafs_tools.dataset.guard import remove_previous_run
    from mafs_tools.dataset.layout import RouteLayout
    from mafs_tools.dataset.manifest import MANIFEST_NAME
    from mafs_tools.dataset.simulation import read_simulation_record
    from mafs_tools.errors import InputError, MafsError

    spec = RouteLayout(out).simulation_json
    if spec.is_file() and not (out / MANIFEST_NAME).is_file():
        try:
            previous: dict[str, Any] | None = read_simulation_record(spec).config
        except (OSError, MafsError):
            previous = None
        if previous == config.to_json():
            return
        raise InputError(
            f"{out}: holds an unfinished simulation with other settings and no manifest, so "
            "--force deletes nothing: rerun it with its settings to finish it, or delete it yourself"
        )
    remove_previous_run(out)


def _track_length(recorded: Any) -> float:
    import numpy as np

    from mafs_tools.geo import local_offsets_m

    lat, lon = recorded
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=float(lon[0]), lat0=float(lat[0]))
    return float(np.hypot(np.diff(east), np.diff(north)).sum()) or 1.0


def _recorded_track(track: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat, lon) degrees of a recorded flight: a DJI SRT or a ``telemetry.csv``."""
    if track.suffix.lower() == ".srt":
        from mafs_tools.telemetry.srt import parse_srt

        series = parse_srt(track)
        return series.lat, series.lon
    from mafs_tools.dataset import read_telemetry_csv

    table = read_telemetry_csv(track)
    return table.lat, table.lon
