"""Data installed with the package: the bundled OpenStreetMap extract (``osm/``).

Read through :func:`bundled_file`, never by a path into the source tree, so that an
installed wheel finds them too.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from importlib.resources import as_file, files
from pathlib import Path

HELSINKI_OSM = "osm/Helsinki.osm.pbf"
"""Central Helsinki, about 1.0 km x 1.7 km (© OpenStreetMap contributors, ODbL-1.0)."""


@contextmanager
def bundled_file(name: str) -> Iterator[Path]:
    """A real filesystem path of the package data file ``name`` while the context lasts."""
    with as_file(files(__name__).joinpath(name)) as path:
        yield Path(path)
