"""The ``--set KEY=VALUE`` and ``--show-config`` options every configurable command shares.

The grammar and its checks live in :mod:`mafs_tools.config`; this module only adds the
two click options and prints a configuration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def settings_options(what: str) -> Callable[[F], F]:
    """Add ``--set KEY=VALUE`` (repeatable, as ``overrides``) and ``--show-config``."""

    def decorate(command: F) -> F:
        command = click.option(
            "--show-config",
            is_flag=True,
            help="Print every setting with its value and where it came from, and stop.",
        )(command)
        return click.option(
            "--set",
            "overrides",
            multiple=True,
            metavar="KEY=VALUE",
            help=f"Override one {what} (repeatable): a dotted key and a YAML value; "
            "--show-config lists the keys.",
        )(command)

    return decorate


def show(configured: Any) -> None:
    """Print a :class:`mafs_tools.config.Configured` (``key: value  # source`` lines)."""
    click.echo(configured.show(), nl=False)


def given_options(ctx: click.Context, keys: dict[str, str]) -> list[Any]:
    """Settings for the options the user typed: ``keys`` maps a parameter name to its
    dotted key; each setting's source is the option's flag (``--particles``)."""
    from mafs_tools.config import Setting

    settings = []
    by_name = {p.name: p for p in ctx.command.params}
    for name, key in keys.items():
        if ctx.get_parameter_source(name) is not click.core.ParameterSource.COMMANDLINE:
            continue
        param = by_name[name]
        flag = max(param.opts, key=len) if isinstance(param, click.Option) else name
        settings.append(Setting(key, ctx.params[name], flag))
    return settings
