"""``mafs bench``: benchmark suites -> the paper's Table II (Markdown and CSV)."""

from __future__ import annotations

from pathlib import Path

import click

SUITE_NAMES = ("fixed200", "variable", "kidnap", "hard", "smoke")


@click.command()
@click.argument("suite", type=click.Choice(SUITE_NAMES))
@click.option(
    "--work",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("bench-work"),
    show_default=True,
    help="Where maps and simulated routes are kept (reused between runs).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Results folder (default: WORK/SUITE/results).",
)
@click.option("--seeds", type=click.IntRange(1), help="Number of seeds (default: the suite's).")
@click.option("--methods", help="Comma-separated subset of the suite's methods.")
@click.option(
    "--doc",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Markdown file whose section for this suite is regenerated (docs/benchmarks.md).",
)
@click.option("--device", default="cpu", show_default=True)
@click.option("--quiet", is_flag=True)
def bench(
    suite: str,
    work: Path,
    out: Path | None,
    seeds: int | None,
    methods: str | None,
    doc: Path | None,
    device: str,
    quiet: bool,
) -> None:
    """Run a benchmark SUITE: simulated flights x methods x seeds.

    Suites: fixed200 (SWA-PF and every baseline at 200 m), variable (150-500 m, 40,000
    particles), kidnap (a 500 m jump mid-flight), hard (the hard preset), smoke (quick).
    """
    from localization.bench import SUITES, run_suite, update_document, write_results

    chosen = SUITES[suite]
    wanted = tuple(m.strip() for m in methods.split(",")) if methods else None
    if wanted:
        unknown = sorted(set(wanted) - {"swa", "ncc", "hist", "mi", "orb"})
        if unknown:
            raise click.BadParameter(
                f"unknown methods: {', '.join(unknown)}", param_hint="--methods"
            )
    runs = run_suite(chosen, work, seeds, wanted, progress=not quiet, device=device)
    results = out or work / suite / "results"
    markdown = write_results(results, chosen, runs)
    if doc is not None:
        update_document(doc, chosen, markdown)
    click.echo(markdown)
