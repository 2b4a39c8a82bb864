"""``mafs simulate``: a synthetic flight over a semantic map."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from mafs_tools.cli.limits import max_memory_option
from mafs_tools.cli.options import (
    echo_json,
    json_option,
    options_object,
    out_option,
    verbosity_options,
)
from mafs_tools.cli.settings import given_options, setting_option, settings_options, show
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

    from mafs_tools.simulate.route import SimulationConfig, SimulationResult

F = TypeVar("F", bound=Callable[..., Any])


SIMULATION_SETTINGS = "mafs_tools.simulate.settings:SimulationSettings"
"""The configuration every flight option is a key of (``--set`` reaches them all)."""


def simulate_setting(*decls: str, key: str, **kwargs: Any) -> Callable[[F], F]:
    """An option for one key of :data:`SIMULATION_SETTINGS` (no default of its own)."""
    return setting_option(*decls, key=key, root=SIMULATION_SETTINGS, **kwargs)


def _parse_altitude(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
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
    help="Map/view disagreement preset (mafs_tools/configs/presets/PRESET.yaml), under the "
    "options and --set.",
)
@settings_options(
    "setting, e.g. --set plan.length_m=500 or --set confusion_share=0.2 (a bare "
    "disagreement key means disagreement.KEY)"
)
@simulate_setting(
    "--seed",
    key="seed",
    type=click.IntRange(0),
    help="Seed of every random choice (same seed, same route).",
)
@simulate_setting(
    "--path",
    "kind",
    key="plan.kind",
    type=click.Choice(["smooth", "lawnmower", "track"]),
    help="Flight path: a smooth random curve, a lawnmower survey, or a recorded --track.",
)
@click.option(
    "--track",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="telemetry.csv or DJI .SRT of a recorded flight, for --path track.",
)
@simulate_setting(
    "--length",
    "length_m",
    key="plan.length_m",
    type=click.FloatRange(min=1),
    help="Path length, metres.",
)
@simulate_setting(
    "--speed",
    "speed_mps",
    key="plan.speed_mps",
    type=click.FloatRange(min=0.1),
    help="Ground speed, m/s.",
)
@simulate_setting(
    "--rate",
    "rate_hz",
    key="plan.rate_hz",
    type=click.FloatRange(min=0.01),
    help="Frames per second.",
)
@simulate_setting(
    "--altitude",
    key="plan.altitude_m",
    callback=_parse_altitude,
    help="Height above ground in metres, or a LOW-HIGH range.",
)
@simulate_setting(
    "--yaw",
    "yaw_mode",
    key="plan.yaw_mode",
    type=click.Choice(["track", "independent"]),
    help="Camera yaw: along the flight direction, or turning on its own.",
)
@simulate_setting(
    "--margin",
    "margin_m",
    key="plan.margin_m",
    type=click.FloatRange(min=0),
    help="Distance kept from the map edge, metres.",
)
@simulate_setting("--camera", "camera_name", key="camera", help="Camera preset.")
@simulate_setting(
    "--frame-width",
    key="frame_width_px",
    type=click.IntRange(16, 8192),
    help="Width of the written frames, px.",
)
@simulate_setting(
    "--format",
    "frame_format",
    key="frame_format",
    type=click.Choice(["jpg", "png"]),
    help="Image format of the frames.",
)
@click.option(
    "--map-image/--no-map-image",
    default=None,
    help="Render map/img.png when the map has none (default: for maps up to 40 Mpx).",
)
@simulate_setting(
    "--kidnap-frame",
    key="plan.kidnap_frame",
    type=click.IntRange(1),
    help="Kidnapped UAV: the true path jumps at this frame (odometry does not see it).",
)
@simulate_setting(
    "--kidnap-distance",
    "kidnap_m",
    key="plan.kidnap_m",
    type=click.FloatRange(min=0),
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
    run_simulate(options_object(SimulateArgs, params), click.get_current_context())


@dataclass(frozen=True)
class SimulateArgs:
    """The options of ``mafs simulate`` that are not simulation settings (those are read
    through their :class:`~mafs_tools.cli.settings.SettingOption` into a
    :class:`mafs_tools.simulate.settings.SimulationSettings`)."""

    map_dir: Path
    out: Path
    preset: str
    overrides: tuple[str, ...]
    show_config: bool
    track: Path | None
    map_image: bool | None
    video_fps: float | None
    force: bool
    as_json: bool
    quiet: bool
    max_memory: int | None


def run_simulate(args: SimulateArgs, ctx: click.Context) -> None:
    """Configure, check the inputs, simulate the flight and print its summary (see
    :func:`simulate`)."""
    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from mafs_tools.simulate.route import simulate_route
    from mafs_tools.simulate.settings import simulation_settings

    configured = simulation_settings(args.preset, given_options(ctx), args.overrides)
    if configured.value.plan.kind == "track" and args.track is None:
        raise click.BadParameter("--path track needs --track FILE", param_hint="--track")
    recorded = _recorded_track(args.track) if args.track is not None else None
    if recorded is not None:
        length = _track_length(recorded)
        configured = configured.resolved("plan.length_m", length, "the --track's length")
    if args.show_config:
        show(configured)
        return
    settings = configured.value
    check_output_apart(args.out, [args.map_dir, args.track])
    config = settings.config(args.preset)
    _check_resources(config, args.map_dir, args.out, args.max_memory)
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
    _report(args, config, result)


def _report(args: SimulateArgs, config: SimulationConfig, result: SimulationResult) -> None:
    """One summary line, or one JSON object with ``--json``."""
    frames = len(result.route.frames)
    if args.as_json:
        summary = {
            "out": str(args.out),
            "frames": frames,
            "preset": args.preset,
            "seed": config.seed,
            "mask_miou": round(result.mask_miou, 4),
            "map_view_miou": round(result.map_view_miou, 4),
        }
        echo_json(summary)
        return
    click.echo(
        f"wrote {args.out}: {frames} frames, preset {args.preset}, seed {config.seed}; "
        f"mask mIoU vs true view {result.mask_miou:.3f}, "
        f"true view vs map {result.map_view_miou:.3f}"
    )


def _check_resources(
    config: SimulationConfig, map_dir: Path, out: Path, max_memory: int | None
) -> None:
    """Refuse a flight whose frames would not fit in memory or on the disk."""
    from mafs_tools.dataset import MapDir
    from mafs_tools.resources import check_disk, check_memory

    frames = config.plan.frames
    georef = MapDir.open(map_dir).georef
    what = f"a flight of {frames:.3g} frames (--length {config.plan.length_m:g})"
    memory = (
        frames * FRAME_STATE_BYTES + float(georef.width) * georef.height * WORLD_BYTES_PER_PIXEL
    )
    check_memory(memory, max_memory, what)
    width, height = config.frame_size
    check_disk(frames * width * height * DISK_BYTES_PER_PIXEL, out, what)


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
    return max(1.0, float(np.hypot(np.diff(east), np.diff(north)).sum()))


def _recorded_track(track: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat, lon) degrees of a recorded flight: a DJI SRT or a ``telemetry.csv``."""
    if track.suffix.lower() == ".srt":
        from mafs_tools.telemetry.srt import parse_srt

        series = parse_srt(track)
        return series.lat, series.lon
    from mafs_tools.dataset import read_telemetry_csv

    table = read_telemetry_csv(track)
    return table.lat, table.lon
