"""Entry point of the ``mafs`` command.

Subcommands are registered in :data:`SUBCOMMANDS`; each module imports only click at import
time, so ``mafs --help`` stays fast. :func:`main` runs the command in-process and returns
its exit code, which is how the tests call it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

import click

from mafs_tools import __version__
from mafs_tools.errors import MafsError

SUBCOMMANDS: dict[str, str] = {
    "annotations": "mafs_tools.cli.annotations:annotations",
    "bench": "mafs_tools.cli.bench:bench",
    "check": "mafs_tools.cli.check:check",
    "export": "mafs_tools.cli.export:export",
    "extract": "mafs_tools.cli.extract:extract",
    "localize": "mafs_tools.cli.localize:localize",
    "osm": "mafs_tools.cli.osm:osm",
    "segment": "mafs_tools.cli.segment:segment",
    "simulate": "mafs_tools.cli.simulate:simulate",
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
def cli() -> None:
    """mafs: vision-based UAV localisation without GNSS (SWA-PF).

    Build georeferenced datasets, semantic maps and simulated flights, and localise a UAV
    on a semantic satellite map.
    """


def main(args: Sequence[str] | None = None) -> int:
    """Run ``mafs`` with ``args``; returns the exit code instead of exiting.

    A :class:`MafsError` prints its message on one line (no traceback) and returns its
    exit code: 2 for bad input, 1 otherwise.
    """
    try:
        result = cli.main(args=list(args) if args is not None else None, standalone_mode=False)
    except MafsError as exc:
        click.echo(f"mafs: error: {exc}", err=True)
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.Abort:
        click.echo("mafs: aborted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    return result if isinstance(result, int) else 0


def entry_point() -> None:
    """Console-script entry: ``sys.exit(main())``."""
    sys.exit(main())


if __name__ == "__main__":  # torchrun -m mafs_tools.cli.main train ...
    sys.exit(main())
