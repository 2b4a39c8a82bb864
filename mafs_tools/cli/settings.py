"""The ``--set KEY=VALUE`` and ``--show-config`` options every configurable command shares,
and :class:`SettingOption`, an option that stands for one setting.

The grammar, its checks and the one order of the layers live in :mod:`mafs_tools.config`;
this module adds the click options and prints a configuration. A :class:`SettingOption`
has no default of its own (None): typed, it is a setting of the ``options`` layer
(:func:`given_options`); left out, the value below it stands (the dataclass default, the
file). Its help shows the dataclass default, read from the configuration's root class.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


class SettingOption(click.Option):
    """A click option for the dotted ``key`` of the configuration class named by ``root``
    (``"localization.types:RunConfig"``, imported only when help is shown; None: the value
    below the option comes from a file, e.g. a bench suite's, and its help says so)."""

    def __init__(
        self, *args: Any, key: str, root: str | None, shows_default: bool = True, **kwargs: Any
    ) -> None:
        if kwargs.pop("default", None) is not None:
            raise TypeError(f"{key}: a setting option takes its default from {root}")
        super().__init__(*args, default=None, **kwargs)
        self.key = key
        self.root = root
        self.shows_default = shows_default
        """False where the key's default is another option's (``--altitude-prior``)."""

    def root_class(self) -> type:
        """The configuration class :attr:`key` is a key of."""
        if self.root is None:
            raise ValueError(f"{self.key}: no root class; the default comes from a file")
        module, _, name = self.root.partition(":")
        cls: type = getattr(importlib.import_module(module), name)
        return cls

    def dataclass_default(self) -> Any:
        """The value of :attr:`key` in the root class's defaults."""
        from mafs_tools.config import lookup

        return lookup(self.root_class()(), self.key)

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        record = super().get_help_record(ctx)
        if record is None or self.is_flag or self.root is None or not self.shows_default:
            return record
        from mafs_tools.config import format_value

        default = self.dataclass_default()
        if default is None:
            return record
        return record[0], f"{record[1]}  [default: {format_value(default)}]"


def setting_option(*decls: str, key: str, root: str | None, **kwargs: Any) -> Callable[[F], F]:
    """``click.option`` for one setting (:class:`SettingOption`)."""
    return click.option(*decls, cls=SettingOption, key=key, root=root, **kwargs)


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


def given_options(ctx: click.Context) -> list[Any]:
    """Settings for the :class:`SettingOption` options the user typed, in the command's
    order; each setting's source is the option's flag (``--particles``)."""
    from mafs_tools.config import Setting

    settings = []
    for param in ctx.command.params:
        if not isinstance(param, SettingOption) or param.name is None:
            continue
        if ctx.get_parameter_source(param.name) is not click.core.ParameterSource.COMMANDLINE:
            continue
        flag = max(param.opts, key=len)
        settings.append(Setting(param.key, ctx.params[param.name], flag))
    return settings
