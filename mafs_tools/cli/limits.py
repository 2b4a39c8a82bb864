"""The ``--max-memory`` option shared by the commands that estimate their memory."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def _parse(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    if value is None:
        return None
    from mafs_tools.resources import parse_size

    try:
        return parse_size(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def max_memory_option(function: F) -> F:
    """``--max-memory SIZE`` (bytes as ``8G``, ``512M``); None means 80% of available RAM."""
    return click.option(
        "--max-memory",
        "max_memory",
        callback=_parse,
        metavar="SIZE",
        help="Refuse jobs estimated to need more memory than this (e.g. 8G; "
        "default: 80% of the available RAM).",
    )(function)
