"""``mafs report``: localisation runs (and training runs) -> one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import (
    echo_json,
    existing_dirs_argument,
    json_option,
    out_option,
    verbosity_options,
)


@click.command()
@existing_dirs_argument("run_dirs")
@out_option("The HTML file to write (images inline: it opens offline).", file=True)
@click.option(
    "--train",
    "training_dirs",
    multiple=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="A mafs train output folder whose log.csv gives the training curves (repeatable).",
)
@click.option("--title", default="mafs report", show_default=True, help="Title of the page.")
@json_option
@verbosity_options
def report(
    run_dirs: tuple[Path, ...],
    out: Path,
    training_dirs: tuple[Path, ...],
    title: str,
    as_json: bool,
    verbose: int,
    quiet: bool,
) -> None:
    """Write one HTML page of the mafs localize outputs RUN_DIRS: the map with the true and
    estimated tracks, frames beside their segmentation, the particle cloud converging
    (snapshots and an animated GIF, from runs made with --save-particles), error and
    cluster spread over time, training curves (--train), and a metrics table of the runs
    side by side with the paper's Table II.

    \b
    Example:
      mafs report demo/swa demo/ncc --train demo/segformer --out demo/report.html
    """

    from localization.report import write_report

    inputs = write_report(out, run_dirs, training_dirs, title)
    for run in inputs.runs:
        if run.frames.positions == 0:
            click.echo(f"mafs: warning: {run.path}: the run has no estimated positions", err=True)
    size = out.stat().st_size
    if as_json:
        echo_json({"out": str(out), "bytes": size, "runs": [str(p) for p in run_dirs]})
    else:
        click.echo(f"wrote {out} ({size / 1e6:.1f} MB, {len(run_dirs)} runs)")
