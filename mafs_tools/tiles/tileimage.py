"""What a tile's bytes may be: a PNG, JPEG or WebP image of a tile's size (256 px, or one of
:data:`TILE_SIZES`), at most :data:`MAX_TILE_BYTES` long.

The size is read from the image header before any pixel is decoded, so a
decompression bomb (a small file declaring 20000 x 20000 pixels) is refused without
inflating it. Every refusal is a :class:`~mafs_tools.errors.TileError` whose message
says what the bytes are instead.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import TileError
from mafs_tools.geo import TILE_SIZE_PX

MAX_TILE_BYTES = 8 * 1024 * 1024
"""Cap on the encoded (and, over HTTP, the transfer-decoded) bytes of one tile: a 512-px
RGBA PNG is at most ~1 MiB, so 8 MiB is never a real tile."""

TILE_SIZES = (TILE_SIZE_PX, 2 * TILE_SIZE_PX, 4 * TILE_SIZE_PX)
"""The tile sizes told apart by their header: 256 px, 512 px (``@2x``, Mapbox-style), 1024 px."""

_SIGNATURES = (
    (b"\x89PNG\r\n\x1a\n", "PNG", ".png"),
    (b"\xff\xd8\xff", "JPEG", ".jpg"),
)


@dataclass(frozen=True)
class TileImage:
    """The header of a tile image: format name (``PNG``, ``JPEG``, ``WEBP``), the file
    suffix it is cached under, and its size in pixels."""

    format: str
    suffix: str
    width: int
    height: int


def _sniff(data: bytes) -> tuple[str, str]:
    for signature, name, suffix in _SIGNATURES:
        if data.startswith(signature):
            return name, suffix
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WEBP", ".webp"
    start = data[:16].decode("ascii", "replace")
    printable = "".join(c if c.isprintable() else "." for c in start)
    raise TileError(f"is not a PNG, JPEG or WebP image ({len(data)} bytes starting {printable!r})")


def probe_tile(data: bytes, sizes: tuple[int, ...] = (TILE_SIZE_PX,)) -> TileImage:
    """The header of an encoded tile, checked: a known format, at most
    :data:`MAX_TILE_BYTES`, square of one of ``sizes`` pixels. No pixel is decoded."""
    from PIL import JpegImagePlugin, PngImagePlugin, WebPImagePlugin

    if len(data) > MAX_TILE_BYTES:
        raise TileError(f"is {len(data):,} bytes, over the {MAX_TILE_BYTES:,}-byte cap of a tile")
    name, suffix = _sniff(data)
    plugins: dict[
        str,
        type[
            PngImagePlugin.PngImageFile
            | JpegImagePlugin.JpegImageFile
            | WebPImagePlugin.WebPImageFile
        ],
    ] = {
        "PNG": PngImagePlugin.PngImageFile,
        "JPEG": JpegImagePlugin.JpegImageFile,
        "WEBP": WebPImagePlugin.WebPImageFile,
    }
    try:
        # The plugin class reads the header only (Image.open would also run Pillow's own
        # decompression-bomb check, which warns or raises on sizes refused here anyway).
        with plugins[name](io.BytesIO(data)) as image:
            width, height = image.size
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        raise TileError(f"is a {name} image whose header does not parse ({exc})") from None
    if width != height or width not in sizes:
        expected = " or ".join(f"{s}x{s}" for s in sizes)
        raise TileError(f"is a {width}x{height} {name} image, not a {expected} tile")
    return TileImage(name, suffix, width, height)


def decode_tile(data: bytes, sizes: tuple[int, ...] = (TILE_SIZE_PX,)) -> NDArray[np.uint8]:
    """(S, S, 3) uint8 RGB pixels of an encoded tile (S one of ``sizes``); a
    :class:`TileError` saying why when the bytes are not such a tile or do not decode whole."""
    from PIL import Image

    header = probe_tile(data, sizes)
    try:
        with Image.open(io.BytesIO(data), formats=[header.format]) as image:
            image.load()
            rgb = image if image.mode == "RGB" else image.convert("RGB")
            return np.asarray(rgb)
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        raise TileError(f"is a {header.format} image that does not decode whole ({exc})") from None
