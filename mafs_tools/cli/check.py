"""``mafs check``: dataset integrity."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import echo_json, json_option


@click.command()
@click.argument("path", type=click.Path(exists=True, file_okay=False, path_type=Path))
@json_option
@click.option(
    "--headers-only",
    is_flag=True,
    help="Read frame image headers instead of decoding every frame (faster, finds less).",
)
def check(path: Path, as_json: bool, headers_only: bool) -> int:
    """Validate a route directory, or every route directory under PATH.

    Reports every problem found (file and line) and exits 1 when any is an error.

    \b
    Example:
      mafs check helsinki/200m
      mafs check datasets/ --json
    """

    from mafs_tools.check import check_path, iter_lines

    report = check_path(path, decode=not headers_only)
    if as_json:
        echo_json(report.to_json(), indent=2)
    else:
        for line in iter_lines(report):
            click.echo(line)
    return 0 if report.ok else 1
