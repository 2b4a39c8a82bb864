"""Reading a JSON metadata file into a validated object: the steps every reader shares."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mafs_tools.errors import DatasetError, InputError, MissingFileError


def read_json_object(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The JSON object in ``path`` (``what`` names the file in the missing-file error).

    Raises :class:`MissingFileError` when there is no file, :class:`DatasetError` when it
    is not UTF-8 JSON or not an object.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, what)
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    return obj


@contextmanager
def json_fields(source: str | os.PathLike[str]) -> Iterator[None]:
    """Turn what building a value from JSON fields raises into one-line
    :class:`DatasetError` naming ``source``: a missing key, a wrong type or value, a value
    the type rejects. DatasetErrors pass through unchanged."""
    try:
        yield
    except DatasetError:
        raise
    except KeyError as missing:
        raise DatasetError(f"{source}: missing field {missing}") from None
    except (TypeError, ValueError, AttributeError, InputError) as exc:
        raise DatasetError(f"{source}: {exc}") from None


def integer_field(obj: dict[str, Any], key: str, source: str | os.PathLike[str]) -> int:
    """``obj[key]`` when it is a JSON integer (not a float, not a bool)."""
    value = obj[key]
    if not isinstance(value, int) or isinstance(value, bool):
        raise DatasetError(f"{source}: {key} must be an integer")
    return value
