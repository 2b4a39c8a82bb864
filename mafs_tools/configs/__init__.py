"""Configuration files installed with the package: ``presets/`` (disagreement presets of
``mafs simulate``) and ``suites/`` (``mafs bench``), one YAML file each.

Light on purpose (no numpy, no torch): the CLI lists the names for its choices.
"""

from __future__ import annotations

import sys
from importlib.resources import files
from typing import TYPE_CHECKING

from mafs_tools.errors import ConfigError

if TYPE_CHECKING:
    if sys.version_info >= (3, 11):
        from importlib.resources.abc import Traversable
    else:  # Python 3.10
        from importlib.abc import Traversable


def config_names(kind: str) -> tuple[str, ...]:
    """The names of the YAML files in ``kind`` (``presets`` or ``suites``), in the order the
    documentation lists them."""
    folder = files(__name__).joinpath(kind)
    names = [p.name.removesuffix(".yaml") for p in folder.iterdir() if p.name.endswith(".yaml")]
    order = _ORDER.get(kind, ())
    return tuple(sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n)))


def config_file(kind: str, name: str) -> Traversable:
    """The YAML file ``kind/name.yaml``; raises :class:`ConfigError` listing the choices."""
    path = files(__name__).joinpath(kind).joinpath(f"{name}.yaml")  # one name a call: 3.10
    if not path.is_file():
        raise ConfigError(
            f"unknown {kind.removesuffix('s')} {name!r}: use {', '.join(config_names(kind))}"
        )
    return path


_ORDER: dict[str, tuple[str, ...]] = {
    "presets": ("clean", "paper", "hard"),
    "suites": (
        "fixed200",
        "variable",
        "kidnap",
        "hard",
        "repetitive",
        "repetitive-hard",
        "repetitive-free-altitude",
        "repetitive-barometer",
        "segmentation-quality",
        "model",
        "smoke",
    ),
}
