"""Entry point of the ``mafs`` command.

Subcommands are registered in :data:`SUBCOMMANDS`; each module imports only click at import
time, so ``mafs --help`` stays fast. :func:`main` runs the command in-process and returns
its exit code, which is how the tests call it.
"""

from __future__ import annotations

import importlib
import os
import sys
import traceback
from collections.abc import Sequence

import click

from mafs_tools import __version__
from mafs_tools.errors import MafsError

SUBCOMMANDS: dict[str, str] = {
    "annotations": "mafs_tools.cli.annotations:annotations_group",
    "bench": "mafs_tools.cli.bench:bench",
    "check": "mafs_tools.cli.check:check",
    "export": "mafs_tools.cli.export:export",
    "extract": "mafs_tools.cli.extract:extract",
    "localize": "mafs_tools.cli.localize:localize",
    "osm": "mafs_tools.cli.osm:osm",
    "report": "mafs_tools.cli.report:report",
    "run": "mafs_tools.cli.run:run",
    "segment": "mafs_tools.cli.segment:segment",
    "simulate": "mafs_tools.cli.simulate:simulate",
    "tiles": "mafs_tools.cli.tiles:tiles",
    "train": "mafs_tools.cli.train:train",
}
"""Subcommand name -> ``module:attribute`` of its click command."""


class MafsGroup(click.Group):
    """A group that loads subcommands from :data:`SUBCOMMANDS` and reports MafsErrors."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(SUBCOMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = SUBCOMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attribute = target.split(":")
        return getattr(importlib.import_module(module_name), attribute)


@click.group(cls=MafsGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mafs")
@click.option(
    "--debug",
    is_flag=True,
    help="Show the full traceback of an unexpected error (also MAFS_DEBUG=1).",
)
def cli(debug: bool) -> None:
    """mafs: vision-based UAV localisation without GNSS (SWA-PF).

    Build georeferenced datasets, semantic maps and simulated flights, train and export
    the segmenters, localise a UAV on a semantic satellite map, and report on it. Every
    subcommand's --help shows an example; `make demo` runs them all in sequence.

    \b
    Example:
      mafs osm data/osm/Helsinki.osm.pbf --map helsinki/map --image
      mafs simulate helsinki/map --out helsinki/200m --preset paper
      mafs localize helsinki/200m --masks --out helsinki/swa
      mafs report helsinki/swa --out report.html
    """


def _debug_requested(argv: list[str]) -> bool:
    """``--debug`` among the group's own options (before the subcommand), or MAFS_DEBUG=1."""
    if os.environ.get("MAFS_DEBUG", "") not in ("", "0"):
        return True
    for item in argv:
        if item == "--debug":
            return True
        if not item.startswith("-"):
            return False
    return False


def _one_line(text: str) -> str:
    return " ".join(text.split())


def main(args: Sequence[str] | None = None) -> int:
    """Run ``mafs`` with ``args``; returns the exit code instead of exiting.

    A :class:`MafsError` prints its message on one line (no traceback) and returns its
    exit code: 2 for bad input, 1 otherwise. An operating-system error on a named file
    (unwritable output, full disk) is one line and exit 2; anything else unexpected is one
    line and exit 1, with the traceback under ``mafs --debug``.
    """
    argv = list(args) if args is not None else sys.argv[1:]
    debug = _debug_requested(argv)
    try:
        result = cli.main(args=argv, prog_name="mafs", standalone_mode=False)
    except MafsError as exc:
        click.echo(f"mafs: error: {_one_line(str(exc))}", err=True)
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.Abort as exc:
        if isinstance(exc.__cause__, EOFError):  # click turns any EOFError into Abort
            return _unexpected(exc.__cause__, debug)
        click.echo("mafs: aborted", err=True)
        return 130
    except click.UsageError as exc:  # one line, with where to look
        where = exc.ctx.command_path if exc.ctx is not None else "mafs"
        click.echo(f"mafs: error: {_one_line(exc.format_message())} (see {where} --help)", err=True)
        return exc.exit_code
    except click.ClickException as exc:
        click.echo(f"mafs: error: {_one_line(exc.format_message())}", err=True)
        return exc.exit_code
    except OSError as exc:
        if debug:
            traceback.print_exc()
        if exc.filename is not None:
            click.echo(f"mafs: error: {exc.filename}: {exc.strerror or exc}", err=True)
            return 2
        return _unexpected(exc, debug, printed=debug)
    except Exception as exc:
        return _unexpected(exc, debug)
    return result if isinstance(result, int) else 0


def _unexpected(exc: BaseException, debug: bool, printed: bool = False) -> int:
    """One line for an error mafs did not foresee; the traceback with ``--debug``."""
    if debug and not printed:
        traceback.print_exception(exc)
    reason = _one_line(str(exc)) or "no message"
    hint = "" if debug else " (run mafs --debug ... for the traceback)"
    click.echo(f"mafs: unexpected error: {type(exc).__name__}: {reason[:300]}{hint}", err=True)
    return 1


def entry_point() -> None:
    """Console-script entry: ``sys.exit(main())``."""
    sys.exit(main())


if __name__ == "__main__":  # torchrun -m mafs_tools.cli.main train ...
    sys.exit(main())
