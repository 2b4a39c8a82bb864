"""Exceptions raised by mafs.

Every error a user can cause derives from :class:`MafsError` and also from the matching
built-in exception, so callers may catch either. The CLI prints the message of a
``MafsError`` on one line, without a traceback, and exits with its ``exit_code``.
"""

from __future__ import annotations


class MafsError(Exception):
    """Base class of all mafs errors. ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class InputError(MafsError, ValueError):
    """Bad input given by the user: a file, a value, an option. CLI exit code 2."""

    exit_code = 2


class DatasetError(InputError):
    """A dataset file is missing, malformed or inconsistent with the layout contract."""


class FormatError(InputError):
    """A file could not be parsed as the format it claims to be."""


class GeoreferenceError(InputError):
    """A georeference is invalid, or a position lies outside a map."""


class ConfigError(InputError):
    """A configuration value or file is invalid."""


class CheckpointError(InputError):
    """A weights file cannot be read safely, or does not fit the model it is loaded into."""


class ModelError(InputError):
    """An exported model does not fit what mafs feeds it (an (N, 3, H, W) RGB batch at its
    card's size) or what it must produce (finite (N, C, H, W) logits of the schema's
    classes, class ids among them)."""


class OutputError(MafsError, OSError):
    """An output cannot be written (no space left on the device, a file over the file
    system's size limit, a read-only folder). CLI exit code 2; nothing partial is left under
    the output's name. ``reason`` says why, without the path."""

    exit_code = 2

    def __init__(
        self, target: object, reason: str, hint: str = "free some space or write elsewhere"
    ) -> None:
        super().__init__(f"{target}: cannot write: {reason}" + (f"; {hint}" if hint else ""))
        self.target = target
        self.reason = reason


class MissingFileError(MafsError, FileNotFoundError):
    """A required file does not exist. CLI exit code 2."""

    exit_code = 2

    def __init__(self, path: object, what: str = "file") -> None:
        super().__init__(f"{path}: {what} not found")
        self.path = path


class TileError(InputError):
    """One tile cannot be used (too large, not an image, refused by its server...). A
    stitch lists such a tile as missing with this message as the reason."""
