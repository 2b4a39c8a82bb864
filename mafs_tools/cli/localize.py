"""``mafs localize``: SWA-PF (or a baseline) on a route directory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from localization.names import ADAPTIVE_SCHEMES, LIKELIHOOD_NAMES, RESAMPLER_NAMES
from mafs_tools.cli.limits import max_memory_option
from mafs_tools.cli.options import (
    echo_json,
    existing_dirs_argument,
    json_option,
    options_object,
    out_option,
    verbosity_options,
)
from mafs_tools.cli.run_settings import (
    resolved_run,
    run_setting,
    start_settings,
    view_settings,
)
from mafs_tools.cli.settings import given_options, settings_options, show

if TYPE_CHECKING:
    from localization.batch import RouteJob
    from localization.config import FilterConfig
    from localization.types import LocalizeOptions, RunConfig

PARTICLE_BYTES = 256
"""Memory per particle, bytes, over a whole run: the state (five (N,) float32 tensors,
:class:`localization.state.Particles`) and its resampled and propagated copies,
weights, log-likelihoods and index arrays (measurement temporaries are chunked, so they
do not grow with N)."""


def _parse_altitude_prior(
    ctx: click.Context, param: click.Parameter, value: str | None
) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        parts = [float(v) for v in value.split(",")]
    except ValueError:
        raise click.BadParameter(f"expected ALT_M[,SIGMA_M], got {value!r}") from None
    if len(parts) not in (1, 2):
        raise click.BadParameter(f"expected ALT_M[,SIGMA_M], got {value!r}")
    alt, sigma = parts[0], parts[1] if len(parts) == 2 else 5.0
    if sigma <= 0 or alt - 2 * sigma <= 0:
        raise click.BadParameter(f"need SIGMA > 0 and ALT - 2 SIGMA > 0, got {value!r}")
    return alt - 2 * sigma, alt + 2 * sigma


@click.command()
@existing_dirs_argument("route_dirs")
@out_option("Output folder; with several routes, OUT/<route folder name>/ for each.")
@click.option(
    "--masks", "use_masks", is_flag=True, help="Use the route's labels/*.png as the UAV masks."
)
@click.option(
    "--model",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Segment frames with an exported model (.onnx from mafs export).",
)
@start_settings("swa: SWA-PF on semantic masks; ncc, hist, mi, orb: baselines on the RGB frames.")
@run_setting(
    "--min-particles",
    key="filter.adaptive.min_particles",
    type=click.IntRange(10),
    help="Fewest particles the adaptive schedule shrinks to once converged.",
)
@run_setting(
    "--adaptive",
    key="filter.adaptive.scheme",
    type=click.Choice(ADAPTIVE_SCHEMES),
    help="Particle-count schedule: shrink after convergence, KLD-sampling, or fixed.",
)
@run_setting(
    "--altitude-prior",
    key="filter.altitude.range_m",
    shows_default=False,
    callback=_parse_altitude_prior,
    help="ALT_M[,SIGMA_M]: known height above the mapped ground at the first frame (the "
    "take-off point's height above the area plus the barometric relative height); "
    "replaces --altitude-range by ALT +- 2 SIGMA (SIGMA default 5 m).",
)
@run_setting(
    "--likelihood",
    key="filter.likelihood.function",
    type=click.Choice(LIKELIHOOD_NAMES),
    help="Cost -> likelihood: exp(-cost/scale), or the paper's inverse square.",
)
@run_setting(
    "--likelihood-scale",
    key="filter.likelihood.scale",
    type=click.FloatRange(min=1e-6),
    help="Cost per e-fold of the exponential likelihood (default: per method).",
)
@run_setting(
    "--resampler",
    key="filter.resampling.scheme",
    type=click.Choice(RESAMPLER_NAMES),
    help="Resampling scheme.",
)
@view_settings("Stop after this many frames.")
@run_setting(
    "--fields-cache",
    key="localize.fields_cache",
    metavar="DIR",
    type=click.Path(file_okay=False),
    help="Keep the map's distance fields memory-mapped in DIR instead of RAM (big maps: "
    "10 km x 10 km at 0.5 m/px is 2 GB of fields), reused by later runs on the same map "
    "and settings. CPU only; the same costs and trajectory.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="YAML file of filter.* and localize.* settings (under the options and --set).",
)
@settings_options("filter.* or localize.* setting, e.g. --set filter.motion.position_m=3")
@click.option(
    "--jobs", type=click.IntRange(1), default=1, show_default=True, help="Local processes."
)
@click.option(
    "--ray",
    metavar="auto|ADDRESS|local",
    help="One task per route on a Ray cluster (pip install 'mafs[ray]').",
)
@click.option("--no-plots", is_flag=True, help="Skip trajectory.png and error.png.")
@click.option(
    "--save-particles",
    is_flag=True,
    help="Also write OUT/particles.npz: 400 particles per frame, for mafs report.",
)
@json_option
@verbosity_options
@max_memory_option
def localize(**params: Any) -> None:
    """Localise the UAV of each ROUTE_DIR on its semantic map.

    Writes OUT/trajectory.csv (every frame) and, scored against the route's telemetry,
    OUT/metrics.json, OUT/trajectory.png and OUT/error.png. With several routes, each
    goes to OUT/<route folder name>/, they run on --jobs processes (or --ray), and a
    route finished with the same settings is skipped. Each OUT also gets the track as
    trajectory.geojson, .gpx and .kml, and scored.csv (estimate, truth and error per
    frame, scored after the run). Prints a one-line summary per route (--json: an object).

    \b
    Example:
      mafs localize helsinki/200m --masks --particles 5000 --altitude-range 100-300 --out swa
      mafs localize helsinki/200m --model runs/segformer/best.onnx --out swa-model
      mafs localize helsinki/200m --method ncc --out ncc
    """
    run_localize(options_object(LocalizeArgs, params), click.get_current_context())


@dataclass(frozen=True)
class LocalizeArgs:
    """The options of ``mafs localize`` that are not run settings (those are read through
    their :class:`~mafs_tools.cli.settings.SettingOption` into a
    :class:`localization.types.RunConfig`)."""

    route_dirs: tuple[Path, ...]
    out: Path
    use_masks: bool
    model: Path | None
    config_path: Path | None
    overrides: tuple[str, ...]
    show_config: bool
    jobs: int
    ray: str | None
    no_plots: bool
    save_particles: bool
    as_json: bool
    quiet: bool
    max_memory: int | None


def run_localize(args: LocalizeArgs, ctx: click.Context) -> None:
    """Configure, check every input, then localise each route (see :func:`localize`)."""
    from localization.batch import RouteJob
    from localization.types import RunConfig
    from mafs_tools.config import build, read_yaml

    file = read_yaml(args.config_path) if args.config_path is not None else []
    configured = resolved_run(build(RunConfig, file, given_options(ctx), args.overrides))
    if args.show_config:
        show(configured)
        return
    config, options = _checked_settings(args, configured.value)
    several = len(args.route_dirs) > 1
    shown = configured.show()
    jobs = [
        RouteJob(
            path,
            args.out / path.resolve().name if several else args.out,
            config,
            options,
            shown,
            args.model,
            not args.no_plots,
            save_particles=args.save_particles,
        )
        for path in args.route_dirs
    ]
    _run_jobs(args, jobs)


def _checked_settings(args: LocalizeArgs, run: RunConfig) -> tuple[FilterConfig, LocalizeOptions]:
    """The run's settings, after checking every input."""

    from localization.run import check_prior
    from mafs_tools.dataset import RouteDir
    from mafs_tools.dataset.guard import check_output_apart
    from mafs_tools.resources import check_memory

    config, options = run.filter, run.localize
    check_output_apart(args.out, [*args.route_dirs, args.model])
    if options.fields_cache is not None:
        if options.device != "cpu":
            raise click.BadParameter(
                f"memory-mapped fields are for CPU maps; add --device cpu (got {options.device})",
                param_hint="--fields-cache",
            )
        check_output_apart(
            options.fields_cache, [*args.route_dirs, args.model], option="--fields-cache"
        )
    check_memory(
        config.particles * PARTICLE_BYTES, args.max_memory, f"--particles {config.particles}"
    )
    if options.method == "swa" and args.use_masks == (args.model is not None):
        raise click.UsageError("--method swa needs exactly one of --masks or --model")
    if config.init.method == "prior" and options.prior is None:
        raise click.BadParameter(
            "--init prior needs --prior LAT,LON,ALT_M,YAW_DEG", param_hint="--prior"
        )
    names = [path.resolve().name for path in args.route_dirs]
    if len(set(names)) != len(names):
        raise click.BadParameter("two routes share a folder name", param_hint="ROUTE_DIR")
    for path in args.route_dirs:
        route = RouteDir.open(path)  # every route is valid before any work starts
        if options.prior is not None:
            check_prior(options.prior, route, config.altitude.range_m)
    if args.model is not None and options.method == "swa":
        _probe_model(args.model, options.device)
    return config, options


def _probe_model(model: Path, device: str) -> None:
    """Open ``model`` and run it once on a grey image before any work starts: a model
    that does not fit (its card, its input, its outputs) is refused here in one line."""
    from mafs_tools.inference import Segmenter

    Segmenter(model, device=device).probe()


def _run_jobs(args: LocalizeArgs, jobs: list[RouteJob]) -> None:
    """Run the routes (a pool or Ray for several, skipping finished ones) and print each
    route's summary line (or JSON object)."""
    from dataclasses import replace

    from localization.batch import is_finished, run_job
    from mafs_tools.dataset.guard import output_lock
    from mafs_tools.parallel import run_tasks

    several = len(args.route_dirs) > 1
    if several:
        skipped = [job for job in jobs if is_finished(job)]
        for job in skipped:
            click.echo(f"{job.out}: finished with the same settings; skipped", err=True)
        jobs = [job for job in jobs if job not in skipped]
    with output_lock(args.out):
        if several:
            outputs = run_tasks(run_job, jobs, jobs=args.jobs, ray=args.ray)
        else:
            outputs = iter([(0, run_job(replace(jobs[0], progress=not args.quiet)))])
        for _, summary in outputs:
            if args.as_json:
                dropped = ("line",) if several else ("line", "route", "out")
                summary = {k: v for k, v in summary.items() if k not in dropped}
                echo_json(summary)
            elif "line" in summary:
                click.echo(summary["line"])
