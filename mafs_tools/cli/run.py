"""``mafs run``: localise live, on the aircraft: frames in, a position fix out per frame."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from mafs_tools.cli.options import (
    FiniteFloat,
    echo_json,
    json_option,
    verbosity_options,
)
from mafs_tools.cli.run_settings import resolved_run, start_settings, view_settings
from mafs_tools.cli.settings import given_options, settings_options, show


def _speed(ctx: click.Context, param: click.Parameter, value: str) -> float | None:
    if value == "max":
        return None
    try:
        speed = float(value)
    except ValueError:
        raise click.BadParameter(f"expected a factor > 0 or 'max', got {value!r}") from None
    if not 0 < speed < 1e6:
        raise click.BadParameter(f"expected a factor > 0 or 'max', got {value!r}")
    return speed


def _origin(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    """``LAT,LON[,ALT_M]`` -> a :class:`~mafs_tools.online.sinks.LocalOrigin`."""
    if value is None:
        return None
    from mafs_tools.online.sinks import LocalOrigin

    try:
        values = [float(v) for v in value.split(",")]
    except ValueError:
        raise click.BadParameter(f"expected LAT,LON[,ALT_M], got {value!r}") from None
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"expected LAT,LON[,ALT_M] (finite), got {value!r}")
    if not (-90 <= values[0] <= 90 and -180 <= values[1] <= 180):
        raise click.BadParameter(f"LAT in [-90, 90] and LON in [-180, 180], got {value!r}")
    alt_m = values[2] if len(values) == 3 else 0.0
    return LocalOrigin(lat=values[0], lon=values[1], alt_m=alt_m)


def _message_name(choice: str) -> str:
    """``auto`` as it is; a lower-case MAVLink message name in MAVLink's own capitals."""
    return choice if choice == "auto" else choice.upper()


@click.command("run")
@click.option(
    "--source",
    required=True,
    help="A route folder (replayed at its telemetry times), a video file, a folder of "
    "images (--watch: as they are added), or a stream (rtsp://, udp://, a camera number).",
)
@click.option(
    "--map",
    "map_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="The map folder (default: a route source's own map/).",
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), help="Run folder.")
@click.option("--masks", is_flag=True, help="Replay a route's labels/ as the UAV masks.")
@click.option(
    "--model",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Segment each frame with an exported model (.onnx), in a worker thread.",
)
@start_settings("swa: SWA-PF on semantic masks; ncc, hist, mi, orb: RGB baselines.")
@click.option(
    "--telemetry",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="A video's DJI SRT or flight log: odometry from its track.",
)
@click.option("--mavlink", metavar="URL", help="MAVLink telemetry in, e.g. udpin:0.0.0.0:14550.")
@click.option(
    "--mavlink-clock",
    type=click.Choice(["host", "boot"]),
    default="host",
    show_default=True,
    help="host: live frames; boot: frames stamped on the autopilot's boot clock (replays).",
)
@click.option(
    "--mavlink-horizontal",
    type=click.Choice(["auto", "local_position_ned", "global_position_int", "optical_flow_rad"]),
    default="auto",
    show_default=True,
    help="The MAVLink message of the horizontal step: auto (LOCAL_POSITION_NED, then "
    "GLOBAL_POSITION_INT, then OPTICAL_FLOW_RAD with the rangefinder or height) or that one.",
)
@click.option(
    "--camera",
    "camera_json",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="camera.json of the frames (default: a route's own).",
)
@click.option("--hfov", "hfov_deg", type=FiniteFloat(0, 180, low_open=True), help="Or its HFOV.")
@click.option(
    "--speed",
    default="1",
    callback=_speed,
    show_default=True,
    help="Replay speed of a route or video; 'max': every frame as fast as it is "
    "processed, none dropped.",
)
@click.option("--watch", is_flag=True, help="Keep taking images added to a --source folder.")
@click.option("--time-offset", type=FiniteFloat(), default=0.0, help="Video time -> log time, s.")
@click.option(
    "--mavlink-out",
    metavar="URL",
    help="Fixes out over MAVLink, e.g. udpout:127.0.0.1:14551, tcp:127.0.0.1:5760, /dev/ttyAMA0.",
)
@click.option(
    "--mavlink-out-msg",
    "mavlink_message",
    type=click.Choice(["gps_input", "vision_position_estimate"]),
    default="gps_input",
    show_default=True,
    help="GPS_INPUT (every fix, fix type 0 or 3) or VISION_POSITION_ESTIMATE (valid fixes, "
    "local NED metres about --vision-origin, covariance from the particle spread).",
)
@click.option(
    "--vision-origin",
    callback=_origin,
    metavar="LAT,LON[,ALT_M]",
    help="Origin of VISION_POSITION_ESTIMATE's local frame (ALT_M above the mapped ground, "
    "default 0); default: the first valid fix.",
)
@click.option(
    "--system-id",
    type=click.IntRange(1, 255),
    default=1,
    show_default=True,
    help="MAVLink system id of the fixes (the autopilot's own, usually 1).",
)
@click.option(
    "--component-id",
    type=click.IntRange(0, 255),
    default=220,
    show_default=True,
    help="MAVLink component id of the fixes (220: a GPS).",
)
@click.option(
    "--nmea-out", metavar="URL", help="GGA + RMC out: udp:HOST:PORT or serial:DEV[:BAUD]."
)
@click.option("--jsonl", metavar="PATH|-", help="One JSON object per fix, to a file or stdout.")
@click.option(
    "--ground-alt",
    "ground_amsl_m",
    type=FiniteFloat(-500, 9000),
    help="Height of the mapped ground above sea level, m (MAVLink/NMEA altitude).",
)
@view_settings("Stop after this many fixes.")
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="YAML file of filter.* and localize.* settings (under the options and --set).",
)
@settings_options("filter.* or localize.* setting, e.g. --set filter.motion.position_m=3")
@json_option
@verbosity_options
def run(**params: Any) -> None:
    """Localise live: take frames as they come, send a fix per processed frame.

    Frames that arrive while one is being processed are dropped (latest frame wins),
    and counted. A fix is valid once the filter declares one place; before that, and
    whenever its wrong-mode detector fires, it is sent as "no fix". Ctrl-C (or SIGTERM)
    stops cleanly and writes the run folder: trajectory.csv (+ .geojson/.gpx/.kml),
    online.json (frames processed and dropped, latency p50/p95, MAVLink links lost and
    fixes unsent, OPTICAL_FLOW_RAD messages used and skipped, the autopilot's HEARTBEAT
    missing), and for a replayed route scored.csv and metrics.json. A lost MAVLink link
    is reported and reopened with back-off; --mavlink-out carries mafs's own HEARTBEAT
    (an onboard controller) at 1 Hz; an autopilot not heard on --mavlink for 3 s is
    reported.

    \b
    Example:
      mafs run --source flight.mp4 --telemetry flight.SRT --map map --hfov 82 \\
          --model best.onnx --mavlink-out udpout:127.0.0.1:14551 --out run1
      mafs run --source rtsp://10.0.0.2/cam --mavlink udpin:0.0.0.0:14550 --map map \\
          --hfov 82 --model best.onnx --mavlink-out /dev/ttyAMA0 --nmea-out udp:127.0.0.1:10110
      mafs run --source helsinki/200m --masks --speed 2 --jsonl - --out replay
      mafs run --source rtsp://10.0.0.2/cam --mavlink tcp:127.0.0.1:5760 --map map \\
          --hfov 82 --model best.onnx --mavlink-out tcp:127.0.0.1:5762 \\
          --mavlink-out-msg vision_position_estimate --vision-origin 60.1699,24.9384
    """
    _run(click.get_current_context(), params)


def _run(ctx: click.Context, params: dict[str, Any]) -> None:
    import signal
    import threading

    from localization.types import RunConfig
    from mafs_tools.config import build, read_yaml
    from mafs_tools.online.session import OnlineJob, SinkOptions, run_session, summary

    file = read_yaml(params["config_path"]) if params["config_path"] is not None else []
    configured = resolved_run(build(RunConfig, file, given_options(ctx), params["overrides"]))
    if params["show_config"]:
        show(configured)
        return
    options = configured.value.localize
    if params["masks"] and params["model"] is not None:
        raise click.UsageError("give one of --masks or --model")
    job = OnlineJob(
        source=params["source"], config=configured.value.filter, options=options,
        map_dir=params["map_dir"], out=params["out"], masks=params["masks"],
        model=params["model"], telemetry=params["telemetry"], mavlink=params["mavlink"],
        mavlink_clock=params["mavlink_clock"],
        mavlink_horizontal=_message_name(params["mavlink_horizontal"]),
        camera_json=params["camera_json"],
        hfov_deg=params["hfov_deg"], speed=params["speed"], watch=params["watch"],
        time_offset_s=params["time_offset"],
        sinks=SinkOptions(params["mavlink_out"], params["system_id"], params["component_id"],
                          params["nmea_out"], params["jsonl"], params["ground_amsl_m"],
                          params["mavlink_message"], params["vision_origin"]),
    )  # fmt: skip
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        result, _, links = run_session(
            job, stop, progress=not params["quiet"] and params["jsonl"] != "-"
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    figures = summary(result, links)
    if params["as_json"]:
        echo_json(figures)
    elif params["jsonl"] != "-":
        click.echo(
            f"{figures['frames_processed']} frames localised, {figures['frames_dropped']} "
            f"dropped, {figures['valid_fixes']} valid fixes; latency p50 "
            f"{figures['latency_ms_p50']:.0f} ms, p95 {figures['latency_ms_p95']:.0f} ms",
            err=True,
        )
        if figures.get("mavlink_in_heartbeat_gaps"):
            click.echo(
                f"the autopilot's HEARTBEAT went missing {figures['mavlink_in_heartbeat_gaps']}"
                f" time(s) on --mavlink, the longest for "
                f"{figures['mavlink_in_heartbeat_longest_gap_s']:.1f} s",
                err=True,
            )
