"""Option parsers shared by several subcommands (click callbacks, validated at the edge)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

import click

from mafs_tools.errors import MafsError

T = TypeVar("T")


def comma_floats(
    names: Sequence[str], build: Callable[..., T], unit: str = ""
) -> Callable[[click.Context, click.Parameter, str | None], T | None]:
    """A click callback parsing ``"a,b,..."`` (one float per name) into ``build(**values)``.

    The values are passed to ``build`` by keyword (the lower-cased ``names``), so a
    ``LAT,LON`` option can never hand a longitude over as a latitude. A wrong count, a
    non-number or a value ``build`` rejects is a :class:`click.BadParameter`.
    """
    spelled = ",".join(names) + (f" in {unit}" if unit else "")

    def parse(ctx: click.Context, param: click.Parameter, value: str | None) -> T | None:
        if value is None:
            return None
        try:
            values = [float(v) for v in value.split(",")]
        except ValueError:
            raise click.BadParameter(f"expected {spelled}, got {value!r}") from None
        if len(values) != len(names):
            raise click.BadParameter(
                f"expected {len(names)} values {spelled}, got {len(values)} in {value!r}"
            )
        try:
            return build(**{name.lower(): v for name, v in zip(names, values, strict=True)})
        except (ValueError, MafsError) as exc:
            raise click.BadParameter(f"expected {spelled} ({exc})") from None

    return parse
