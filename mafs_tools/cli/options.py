"""Options every subcommand shares, so that they mean the same everywhere.

- ``--device``: ``auto`` (the default) is CUDA when available, else the CPU.
- ``-v/--verbose`` and ``--quiet``: the level of the ``logging`` messages on stderr;
  ``--quiet`` also hides progress bars.
- ``--json``: print the results as one JSON object on stdout instead of a readable line.
- :func:`comma_floats`: the one parser of ``A,B,...`` options (``--bbox``, ``--prior``...).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from mafs_tools.errors import MafsError

if TYPE_CHECKING:
    from mafs_tools.geo import Bounds

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


def options_object(cls: type[T], params: Mapping[str, Any]) -> T:
    """The command's parameters that the dataclass ``cls`` names, as one typed object
    handed down instead of a long argument list (the others are ignored)."""
    from mafs_tools.config import dataclass_fields

    names = {field.name for field in dataclass_fields(cls)}
    return cls(**{name: value for name, value in params.items() if name in names})


DEVICE_HELP = "auto (CUDA when available, else CPU), cpu, cuda or cuda:N."


def resolve_device(value: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; checks an explicit ``cuda``."""
    value = value.strip().lower()
    if value not in ("auto", "cpu") and not value.startswith("cuda"):
        raise click.BadParameter(
            f"{value!r} is not a device: use auto, cpu, cuda or cuda:N", param_hint="--device"
        )
    if value == "cpu":
        return value
    import torch

    if value == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise click.BadParameter(
            "CUDA is not available on this machine; use --device cpu or auto",
            param_hint="--device",
        )
    return value


def device_callback(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """Check ``--device`` before the command runs (a bad name, an absent GPU); None stays
    None (an option left out)."""
    if value is None:
        return None
    resolve_device(value)
    return value.strip().lower()


def device_option(func: F) -> F:
    """``--device auto|cpu|cuda|cuda:N``, checked before the command runs; the command
    passes it through :func:`resolve_device` (``train`` keeps ``auto`` so that each
    torchrun process picks its own GPU)."""
    return click.option(
        "--device", default="auto", show_default=True, callback=device_callback, help=DEVICE_HELP
    )(func)


def existing_dirs_argument(name: str) -> Callable[[F], F]:
    """A required argument of one or more existing folders (``ROUTE_DIR...``)."""
    return click.argument(
        name,
        nargs=-1,
        required=True,
        type=click.Path(exists=True, file_okay=False, path_type=Path),
    )


def out_option(help: str, *, file: bool = False) -> Callable[[F], F]:
    """The required ``--out`` of a command: a folder, or a file with ``file=True``."""
    return click.option(
        "--out",
        required=True,
        type=click.Path(file_okay=file, dir_okay=not file, path_type=Path),
        help=help,
    )


class FiniteFloat(click.ParamType):
    """A float option that must be finite (click's ``FloatRange`` lets NaN through: every
    comparison with NaN is false) and within ``low``..``high``."""

    name = "float"

    def __init__(
        self, low: float = -math.inf, high: float = math.inf, low_open: bool = False
    ) -> None:
        self.low, self.high, self.low_open = low, high, low_open

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        above = number > self.low if self.low_open else number >= self.low
        if not above or number > self.high:
            low = f"{'>' if self.low_open else '>='} {self.low:g}"
            high = "" if math.isinf(self.high) else f" and <= {self.high:g}"
            self.fail(f"{value!r} is not {low}{high}", param, ctx)
        return number


def echo_json(obj: Any, indent: int | None = None) -> None:
    """Print ``obj`` as one strict JSON document on stdout (NaN and infinities as null)."""
    from mafs_tools.dataset.atomic import json_safe, strict_json

    click.echo(strict_json(json_safe(obj), indent=indent))


def json_option(func: F) -> F:
    """``--json``: results as one JSON object on stdout."""
    return click.option(
        "--json", "as_json", is_flag=True, help="Print the results as one JSON object on stdout."
    )(func)


class _Formatter(logging.Formatter):
    """``mafs: warning: message`` (lower-case level names, as the CLI's other messages)."""

    def format(self, record: logging.LogRecord) -> str:
        record.levelname = record.levelname.lower()
        return super().format(record)


def setup_logging(verbose: int, quiet: bool) -> None:
    """Messages of the ``mafs_tools``, ``localization``, ``training`` and ``annotations``
    loggers on stderr: warnings by default, info with ``-v``, debug with ``-vv``, errors only
    with ``--quiet``."""
    if quiet:
        level = logging.ERROR
    elif verbose >= 2:
        level = logging.DEBUG
    elif verbose == 1:
        level = logging.INFO
    else:
        level = logging.WARNING
    handler = logging.StreamHandler()
    handler.setFormatter(_Formatter("mafs: %(levelname)s: %(message)s"))
    for name in ("mafs_tools", "localization", "training", "annotations"):
        logger = logging.getLogger(name)
        logger.handlers = [handler]
        logger.setLevel(level)
        logger.propagate = False


def _verbose_callback(ctx: click.Context, param: click.Parameter, value: int) -> int:
    quiet = bool(ctx.params.get("quiet", False))
    setup_logging(value, quiet)
    return value


def _quiet_callback(ctx: click.Context, param: click.Parameter, value: bool) -> bool:
    setup_logging(int(ctx.params.get("verbose", 0) or 0), value)
    return value


def verbosity_options(func: F) -> F:
    """``-v/--verbose`` (repeatable) and ``--quiet``, both configuring ``logging``."""
    func = click.option(
        "--quiet",
        is_flag=True,
        callback=_quiet_callback,
        help="Only errors on stderr, and no progress bar.",
    )(func)
    return click.option(
        "-v",
        "--verbose",
        count=True,
        callback=_verbose_callback,
        help="More messages on stderr (-v info, -vv debug).",
    )(func)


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


def bounds_from_degrees(west: float, south: float, east: float, north: float) -> Bounds:
    """The ``--bbox WEST,SOUTH,EAST,NORTH`` of ``mafs osm`` and ``mafs tiles``."""
    from mafs_tools.geo import Bounds

    return Bounds(west=west, south=south, east=east, north=north)


BBOX_FIELDS = ("WEST", "SOUTH", "EAST", "NORTH")


def bbox_option(help: str) -> Callable[[F], F]:
    """``--bbox WEST,SOUTH,EAST,NORTH`` in degrees, parsed into a ``Bounds``."""
    return click.option(
        "--bbox", callback=comma_floats(BBOX_FIELDS, bounds_from_degrees, "degrees"), help=help
    )
