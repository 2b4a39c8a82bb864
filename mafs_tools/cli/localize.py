"""``mafs localize``: SWA-PF (or a baseline) on a route directory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


def _parse_prior(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    from mafs_tools.errors import GeoreferenceError
    from mafs_tools.geo import Pose

    try:
        lat, lon, alt, yaw = (float(v) for v in value.split(","))
        return Pose(lat, lon, alt, yaw)
    except (ValueError, GeoreferenceError) as exc:
        raise click.BadParameter(f"expected LAT,LON,ALT_M,YAW_DEG ({exc})") from None


def _parse_range(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value.split("-"))
    except ValueError:
        raise click.BadParameter(f"expected LOW-HIGH in metres, got {value!r}") from None
    if not 0 < low <= high:
        raise click.BadParameter(f"need 0 < LOW <= HIGH, got {value!r}")
    return low, high


@click.command()
@click.argument("route_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--masks", "use_masks", is_flag=True, help="Use the route's labels/*.png as the UAV masks."
)
@click.option(
    "--model",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Segment frames with an exported model (.onnx from mafs export).",
)
@click.option(
    "--method",
    type=click.Choice(["swa", "ncc", "hist", "mi", "orb"]),
    default="swa",
    show_default=True,
)
@click.option("--particles", type=click.IntRange(10), default=5000, show_default=True)
@click.option("--min-particles", type=click.IntRange(10), default=1000, show_default=True)
@click.option(
    "--adaptive", type=click.Choice(["shrink", "kld", "fixed"]), default="shrink", show_default=True
)
@click.option(
    "--init",
    "init_method",
    type=click.Choice(["uniform", "layered", "semantic", "prior"]),
    default="uniform",
    show_default=True,
)
@click.option("--prior", callback=_parse_prior, help="LAT,LON,ALT_M,YAW_DEG for --init prior.")
@click.option(
    "--altitude-range",
    default="100-500",
    callback=_parse_range,
    show_default=True,
    help="Initial altitude range, metres.",
)
@click.option(
    "--likelihood",
    type=click.Choice(["exponential", "inverse_square"]),
    default="exponential",
    show_default=True,
)
@click.option(
    "--likelihood-scale",
    type=click.FloatRange(min=1e-6),
    help="Cost per e-fold of the exponential likelihood (default: per method).",
)
@click.option(
    "--resampler",
    type=click.Choice(["systematic", "stratified", "multinomial", "residual"]),
    default="systematic",
    show_default=True,
)
@click.option(
    "--samples",
    type=click.IntRange(16, 65536),
    default=1024,
    show_default=True,
    help="Mask points per view.",
)
@click.option(
    "--map-resolution",
    type=click.FloatRange(min=0.05),
    default=0.5,
    show_default=True,
    help="Working grid, metres per pixel.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda.")
@click.option("--max-frames", type=click.IntRange(1), help="Stop after this many frames.")
@click.option("--no-plots", is_flag=True, help="Skip trajectory.png and error.png.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def localize(
    route_dir: Path,
    out: Path,
    use_masks: bool,
    model: Path | None,
    method: str,
    particles: int,
    min_particles: int,
    adaptive: str,
    init_method: str,
    prior: Any,
    altitude_range: tuple[float, float],
    likelihood: str,
    likelihood_scale: float | None,
    resampler: str,
    samples: int,
    map_resolution: float,
    seed: int,
    device: str,
    max_frames: int | None,
    no_plots: bool,
    quiet: bool,
) -> None:
    """Localise the UAV of ROUTE_DIR on its semantic map.

    Writes OUT/trajectory.csv (every frame) and, scored against the route's telemetry,
    OUT/metrics.json, OUT/trajectory.png and OUT/error.png.
    """
    import json

    from localization.filter import FilterConfig
    from localization.run import LIKELIHOOD_SCALE, LocalizeOptions, localize_route, write_outputs
    from mafs_tools.dataset import RouteDir

    if method == "swa" and use_masks == (model is not None):
        raise click.UsageError("--method swa needs exactly one of --masks or --model")
    if init_method == "prior" and prior is None:
        raise click.BadParameter(
            "--init prior needs --prior LAT,LON,ALT_M,YAW_DEG", param_hint="--prior"
        )
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise click.BadParameter("CUDA is not available on this machine", param_hint="--device")
    route = RouteDir.open(route_dir)
    config = FilterConfig(
        particles=particles,
        min_particles=min(min_particles, particles),
        adaptive=adaptive,  # type: ignore[arg-type]
        init=init_method,  # type: ignore[arg-type]
        altitude_range_m=altitude_range,
        likelihood=likelihood,  # type: ignore[arg-type]
        exp_scale=likelihood_scale or LIKELIHOOD_SCALE[method],
        resampler=resampler,
    )
    options = LocalizeOptions(
        method=method,  # type: ignore[arg-type]
        samples=samples,
        map_resolution_m=map_resolution,
        seed=seed,
        device=device,
        prior=prior,
        max_frames=max_frames,
    )
    masks = None
    if model is not None and method == "swa":
        from mafs_tools.inference import Segmenter

        segmenter = Segmenter(model, device=device)
        masks = segmenter.route_masks(route)
    result = localize_route(route, config, options, masks=masks, progress=not quiet)
    write_outputs(out, route, result, plots=not no_plots)
    if result.metrics is not None:
        m = result.metrics
        click.echo(
            json.dumps(
                {
                    "rmse_m": round(m.rmse_m, 2),
                    "median_m": round(m.median_m, 2),
                    "recall_at_10": round(m.recall_at_10, 4),
                    "fitting_frame": m.fitting_frame,
                    "finish_time_s": round(m.finish_time_s, 2),
                }
            )
        )
