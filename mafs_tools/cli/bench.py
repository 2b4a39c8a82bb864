"""``mafs bench``: benchmark suites -> the paper's Table II (Markdown and CSV).

``mafs bench SUITE`` runs one suite (a bundled name or a suite YAML file);
``mafs bench merge DIR...`` joins the runs of the shards of one suite into its table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from mafs_tools.cli.options import (
    device_option,
    existing_dirs_argument,
    options_object,
    out_option,
    resolve_device,
    verbosity_options,
)
from mafs_tools.cli.settings import given_options, setting_option, settings_options, show
from mafs_tools.configs import config_names

if TYPE_CHECKING:
    from mafs_tools.benchsuite.suites import SuiteTraining

F = TypeVar("F", bound=Callable[..., Any])


def _description(suite: str) -> str:
    """The ``description`` of a suite file (its help line), read without the harness."""
    from mafs_tools.config import load_yaml, read_yaml_text
    from mafs_tools.configs import config_file
    from mafs_tools.errors import ConfigError

    path = Path(suite) if suite.endswith((".yaml", ".yml")) else config_file("suites", suite)
    try:
        data = load_yaml(read_yaml_text(path), str(path))
    except ConfigError:
        return f"Run the suite {suite}."
    text = data.get("description") if isinstance(data, dict) else None
    return f"{text[0].upper()}{text[1:]}." if isinstance(text, str) and text else suite


def _parse_shard(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    from mafs_tools.parallel import parse_shard

    try:
        return parse_shard(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def _doc_option(command: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--doc",
        type=click.Path(dir_okay=False, path_type=Path),
        help="Markdown file whose section for this suite is regenerated (docs/benchmarks.md).",
    )(command)


@dataclass(frozen=True)
class BenchArgs:
    """The options of ``mafs bench SUITE`` that are not suite settings."""

    work: Path
    out: Path | None
    doc: Path | None
    jobs: int
    ray: str | None
    shard: tuple[int, int] | None
    overrides: tuple[str, ...]
    show_config: bool
    quiet: bool


def _suite_options(command: F) -> F:
    """The options of every ``mafs bench SUITE`` command."""
    decorators: list[Callable[[Any], Any]] = [
        click.option(
            "--work",
            type=click.Path(file_okay=False, path_type=Path),
            default=Path("bench-work"),
            show_default=True,
            help="Where the map, the simulated routes and every finished run are kept.",
        ),
        click.option(
            "--out",
            type=click.Path(file_okay=False, path_type=Path),
            help="Results folder (default: WORK/SUITE/results, or results-shard-I-of-N).",
        ),
        setting_option(
            "--seeds",
            key="seeds",
            root=None,
            type=click.IntRange(1),
            help="Route seeds (default: the suite's).",
        ),
        setting_option(
            "--filter-seeds",
            key="filter_seeds",
            root=None,
            type=click.IntRange(1),
            help="Filter seeds per route seed (default: the suite's, 3 unless it says otherwise).",
        ),
        setting_option(
            "--methods",
            key="methods",
            root=None,
            help="Comma-separated methods (default: the suite's).",
        ),
        _doc_option,
        device_option,
        click.option(
            "--jobs", type=click.IntRange(1), default=1, show_default=True, help="Local processes."
        ),
        click.option(
            "--ray",
            metavar="auto|ADDRESS|local",
            help="Run one task per run on a Ray cluster (pip install 'mafs[ray]').",
        ),
        click.option(
            "--shard",
            callback=_parse_shard,
            metavar="I/N",
            help="Run only route seeds r with r % N == I (0 <= I < N); join with bench merge.",
        ),
        settings_options("suite setting, e.g. --set filter.particles=2000 --set filter_seeds=3"),
        verbosity_options,
    ]
    for decorate in reversed(decorators):
        command = decorate(command)
    return command


def _run_command(suite: str) -> click.Command:
    """The command that runs ``suite`` (a bundled name or a YAML path)."""

    example = f"\n\n\b\nExample:\n  mafs bench {suite} --seeds 2 --doc docs/benchmarks.md"

    @click.command(name=suite, help=_description(suite) + example)
    @_suite_options
    def run(**params: Any) -> None:
        run_bench(suite, options_object(BenchArgs, params), click.get_current_context())

    return run


class RecipeTrainer:
    """The model suite's :class:`~mafs_tools.benchsuite.harness.ModelTrainer`: the CPU
    recipe (``training/configs/segformer_b0_cpu.yaml``) at the suite's ``training``
    sizes, exported to ``out/best.onnx``."""

    def __call__(self, data: Path, out: Path, training: SuiteTraining, progress: bool) -> Path:
        from training.train_export import train_and_export

        return train_and_export(data, out, "cpu", training.overrides(), progress)

    def recipe(self, training: SuiteTraining) -> dict[str, Any]:
        from training.config import segformer_recipe

        return segformer_recipe("cpu", training.overrides()).to_dict()


def run_bench(suite: str, args: BenchArgs, ctx: click.Context) -> None:
    """Configure ``suite``, run it, write its tables (and ``--doc``), print the Markdown."""
    from mafs_tools.benchsuite.harness import run_suite
    from mafs_tools.benchsuite.suites import load_suite
    from mafs_tools.benchsuite.tables import check_document, write_results
    from mafs_tools.config import Setting

    ctx.params["device"] = resolve_device(ctx.params["device"])
    methods = ctx.params["methods"]
    if methods is not None:
        ctx.params["methods"] = [m.strip() for m in methods.split(",") if m.strip()]
    options = [
        *given_options(ctx),
        Setting("localize.device", ctx.params["device"], "--device"),
    ]
    configured = load_suite(suite, options, args.overrides)
    if args.show_config:
        show(configured)
        return
    if args.ray is not None and args.jobs > 1 and args.ray != "local":
        raise click.BadParameter("use --jobs with --ray local only", param_hint="--jobs")
    chosen = configured.value
    if args.doc is not None and args.shard is None:
        check_document(args.doc, chosen)  # before the long run, not after it
    runs = run_suite(
        chosen, args.work, progress=not args.quiet, jobs=args.jobs, ray=args.ray,
        shard=args.shard, trainer=RecipeTrainer(),
    )  # fmt: skip
    shard = args.shard
    default = "results" if shard is None else f"results-shard-{shard[0]}-of-{shard[1]}"
    out = args.out or args.work / chosen.name / default
    markdown = write_results(out, chosen, runs, doc=args.doc if shard is None else None)
    click.echo(markdown)


@click.command(name="merge")
@existing_dirs_argument("folders")
@out_option("Results folder for the joined table.")
@_doc_option
def merge(folders: tuple[Path, ...], out: Path, doc: Path | None) -> None:
    """Join the runs of a suite's shards (their --work folders, or runs-* folders) into
    the table an unsharded run writes.

    \b
    Example:
      mafs bench merge work-0 work-1 --out results --doc docs/benchmarks.md
    """
    from mafs_tools.benchsuite.harness import merge as merge_runs
    from mafs_tools.benchsuite.tables import write_results

    suite, runs = merge_runs(folders)
    markdown = write_results(out, suite, runs, doc=doc)
    click.echo(markdown)


class BenchGroup(click.Group):
    """Subcommands: one per bundled suite (or a suite YAML path), and ``merge``."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [*config_names("suites"), "merge"]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name == "merge":
            return merge
        if cmd_name in config_names("suites") or (
            cmd_name.endswith((".yaml", ".yml")) and Path(cmd_name).is_file()
        ):
            return _run_command(cmd_name)
        return None


@click.group(cls=BenchGroup)
def bench() -> None:
    """Run a benchmark SUITE (simulated flights x methods x seeds -> Table II), or merge
    the shards of one.

    SUITE is a bundled suite (mafs_tools/configs/suites/SUITE.yaml) or a suite YAML file.
    Finished runs are kept under --work and skipped on a rerun.

    \b
    Example:
      mafs bench smoke
      mafs bench fixed200 --seeds 20 --doc docs/benchmarks.md
    """
