"""The run settings ``mafs localize`` and ``mafs run`` share: options for keys of
:class:`localization.types.RunConfig` (no defaults of their own, see
:class:`mafs_tools.cli.settings.SettingOption`), and :func:`resolved_run`, what such a
configuration becomes on this machine."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import click

from localization.names import INIT_METHODS, METHODS
from mafs_tools.cli.options import DEVICE_HELP, comma_floats, device_callback, resolve_device
from mafs_tools.cli.settings import setting_option

if TYPE_CHECKING:
    from localization.types import RunConfig
    from mafs_tools.config import Configured
    from mafs_tools.geo import Pose

F = TypeVar("F", bound=Callable[..., Any])

RUN_CONFIG = "localization.types:RunConfig"
"""The configuration every run setting option is a key of (``--set`` reaches them all)."""

YAW_PRIOR_SIGMA_DEG = 10.0
"""``--yaw-prior telemetry`` without a SIGMA: the compass is good to 10 deg (1 sigma)."""


def run_setting(*decls: str, key: str, **kwargs: Any) -> Callable[[F], F]:
    """An option for one key of :data:`RUN_CONFIG` (no default of its own)."""
    return setting_option(*decls, key=key, root=RUN_CONFIG, **kwargs)


def _pose(lat: float, lon: float, alt_m: float, yaw_deg: float) -> Pose:
    from mafs_tools.geo import Pose

    return Pose(lat=lat, lon=lon, alt_m=alt_m, yaw_deg=yaw_deg)


def parse_range(
    ctx: click.Context, param: click.Parameter, value: str | None
) -> tuple[float, float] | None:
    """``LOW-HIGH`` metres -> (low, high), 0 < low <= high."""
    if value is None:
        return None
    try:
        low, high = (float(v) for v in value.split("-"))
    except ValueError:
        raise click.BadParameter(f"expected LOW-HIGH in metres, got {value!r}") from None
    if not 0 < low <= high:
        raise click.BadParameter(f"need 0 < LOW <= HIGH, got {value!r}")
    return low, high


def parse_yaw_prior(ctx: click.Context, param: click.Parameter, value: str | None) -> float | None:
    """``telemetry[,SIGMA_DEG]`` -> SIGMA_DEG (default :data:`YAW_PRIOR_SIGMA_DEG`);
    ``none`` -> None."""
    if value is None or value.strip().lower() == "none":
        return None
    source, _, sigma = value.partition(",")
    if source.strip().lower() != "telemetry":
        raise click.BadParameter(f"expected telemetry[,SIGMA_DEG] or none, got {value!r}")
    try:
        sigma_deg = float(sigma) if sigma.strip() else YAW_PRIOR_SIGMA_DEG
    except ValueError:
        raise click.BadParameter(f"expected telemetry[,SIGMA_DEG], got {value!r}") from None
    if not 0 < sigma_deg <= 180:
        raise click.BadParameter(f"SIGMA_DEG must be in (0, 180], got {value!r}")
    return sigma_deg


def _stacked(options: list[Callable[[F], F]]) -> Callable[[F], F]:
    """One decorator for ``options``, listed in help order (as if stacked top to bottom)."""

    def decorate(command: F) -> F:
        for option in reversed(options):
            command = option(command)
        return command

    return decorate


def start_settings(method_help: str) -> Callable[[F], F]:
    """``--method``, ``--particles``, ``--init``, ``--prior``, ``--altitude-range`` and
    ``--yaw-prior``: what the filter localises with and where it starts."""
    return _stacked([
        run_setting("--method", key="localize.method", type=click.Choice(METHODS),
                    help=method_help),
        run_setting("--particles", key="filter.particles", type=click.IntRange(10),
                    help="Particles at the start (the paper uses 5,000 to 20,000)."),
        run_setting("--init", "init_method", key="filter.init.method",
                    type=click.Choice(INIT_METHODS),
                    help="Initial particles: uniform over the map, altitude-layered, on the "
                    "class seen at the image centre (offline only), or around --prior."),
        run_setting("--prior", key="localize.prior",
                    callback=comma_floats(("LAT", "LON", "ALT_M", "YAW_DEG"), _pose),
                    help="LAT,LON,ALT_M,YAW_DEG for --init prior."),
        run_setting("--altitude-range", key="filter.altitude.range_m", callback=parse_range,
                    help="Altitude range at the first frame, metres; moved by the odometry's "
                    "height changes, it bounds the altitude over the whole flight."),
        run_setting("--yaw-prior", key="localize.yaw_prior_deg", callback=parse_yaw_prior,
                    help="telemetry[,SIGMA_DEG] or none: keep the yaws within 3 SIGMA of the "
                    "heading the aircraft reports (a route's compass_yaw_deg; for mafs run "
                    "also the SRT's, flight log's or MAVLink's heading; SIGMA default 10 deg). "
                    "On by default where there is a heading; none turns it off."),
    ])  # fmt: skip


def view_settings(frames_help: str) -> Callable[[F], F]:
    """``--samples``, ``--map-resolution``, ``--seed``, ``--device`` and ``--max-frames``."""
    return _stacked([
        run_setting("--samples", key="localize.samples", type=click.IntRange(16, 65536),
                    help="Mask points per view."),
        run_setting("--map-resolution", key="localize.map_resolution_m",
                    type=click.FloatRange(min=0.05), help="Working grid, metres per pixel."),
        run_setting("--seed", key="localize.seed", type=int,
                    help="Seed of the filter's random generator (same seed, same trajectory)."),
        run_setting("--device", key="localize.device", callback=device_callback,
                    help=DEVICE_HELP),
        run_setting("--max-frames", key="localize.max_frames", type=click.IntRange(1),
                    help=frames_help),
    ])  # fmt: skip


def resolved_run(configured: Configured[RunConfig]) -> Configured[RunConfig]:
    """What runs: ``localize.device`` as the device found here (``auto``: CUDA when there;
    a device this machine lacks is refused), an unset ``filter.likelihood.scale`` as the
    method's own scale, and ``filter.adaptive.min_particles`` at most ``filter.particles``."""
    from localization.names import LIKELIHOOD_SCALE

    run = configured.value
    device = run.localize.device
    found = resolve_device(device)
    if found != device:
        configured = configured.resolved("localize.device", found, f"{device} -> {found}")
    if run.filter.adaptive.min_particles > run.filter.particles:
        configured = configured.resolved(
            "filter.adaptive.min_particles", run.filter.particles, "capped at filter.particles"
        )
    if run.filter.likelihood.scale is None:
        scale = LIKELIHOOD_SCALE[run.localize.method]
        configured = configured.resolved(
            "filter.likelihood.scale", scale, f"the {run.localize.method} method's scale"
        )
    return configured
