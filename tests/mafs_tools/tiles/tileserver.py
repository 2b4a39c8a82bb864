"""Test helpers: a real XYZ tile server on loopback, serving PNG tiles cut from a known image, with
faults injected per tile (429 + Retry-After, 500, dropped connection, truncated JPEG,
HTML page with status 200, refusal) and hostile answers (redirect loops and redirects to
``file:``, a body dripping a byte at a time, headers dripping, a body declaring 10 GB, an
endless body, a gzip bomb)."""

from __future__ import annotations

import contextlib
import functools
import gzip
import io
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from mafs_tools.geo import TILE_SIZE_PX, MapGeoref, Tile, tile_bounds

ZOOM = 19
TOP_LEFT = Tile(296_446, 148_152, ZOOM)
"""North-west tile of the served block (southern Finland, 61.38 N)."""
BLOCK = 4
"""The server holds BLOCK x BLOCK tiles."""


def source_image(seed: int = 0, size: int = BLOCK * TILE_SIZE_PX) -> np.ndarray:
    """A smooth random RGB image (compresses like imagery, every pixel distinct enough)."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (size // 16, size // 16, 3), dtype=np.uint8)
    smooth = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    noise = rng.integers(0, 24, (size, size, 3), dtype=np.uint8)
    return np.clip(smooth.astype(np.int16) + noise - 12, 0, 255).astype(np.uint8)


def encode(array: np.ndarray, fmt: str = "PNG") -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format=fmt)
    return buffer.getvalue()


def png_header_only(width: int, height: int) -> bytes:
    """A small PNG whose header declares ``width`` x ``height`` RGB pixels (the shape of a
    decompression bomb: Pillow refuses or warns from the header alone)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = chunk(b"IDAT", zlib.compress(b"\0" * 64))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + idat + chunk(b"IEND", b"")


def cut_tiles(
    image: np.ndarray, top_left: Tile = TOP_LEFT, tile_px: int = TILE_SIZE_PX
) -> dict[Tile, bytes]:
    """``image`` cut into PNG tiles of ``tile_px`` pixels from ``top_left``."""
    rows, cols = image.shape[0] // tile_px, image.shape[1] // tile_px
    tiles = {}
    for j in range(rows):
        for i in range(cols):
            block = image[j * tile_px : (j + 1) * tile_px, i * tile_px : (i + 1) * tile_px]
            tiles[Tile(top_left.x + i, top_left.y + j, top_left.z)] = encode(block)
    return tiles


def expected_crop(
    image: np.ndarray, georef: MapGeoref, top_left: Tile = TOP_LEFT, tile_px: int = TILE_SIZE_PX
) -> np.ndarray:
    """The pixels of ``image`` (the block of ``tile_px`` tiles from ``top_left``) that
    ``georef`` covers."""
    from mafs_tools.tiles.stitch import MosaicPlan

    plan = MosaicPlan.for_georef(georef, tile_px)
    r0 = plan.row0 - top_left.y * tile_px
    c0 = plan.col0 - top_left.x * tile_px
    assert r0 >= 0 and c0 >= 0
    return image[r0 : r0 + georef.height, c0 : c0 + georef.width]


def inner_bbox(margin_px: float = 40.0, size_px: float = 600.0) -> str:
    """A W,S,E,N box inside the served block, not aligned with tile edges."""
    nw = tile_bounds(TOP_LEFT)
    georef = MapGeoref.from_tiles(
        TOP_LEFT, Tile(TOP_LEFT.x + BLOCK - 1, TOP_LEFT.y + BLOCK - 1, ZOOM)
    )
    west, north = georef.pixel_to_lonlat(margin_px + 0.3, margin_px + 0.6)
    east, south = georef.pixel_to_lonlat(margin_px + size_px + 0.2, margin_px + 0.8 * size_px)
    assert nw.west < west < east and south < north < nw.north
    return f"{float(west)},{float(south)},{float(east)},{float(north)}"


@dataclass
class TileServer:
    tiles: dict[Tile, bytes]
    faults: dict[tuple[int, int, int], list[str]] = field(default_factory=dict)
    """Per tile (z, x, y): faults served in order before the tile itself."""
    always: str | None = None
    """A fault served for every request (e.g. ``refuse``)."""
    log: list[tuple[float, str, str, str]] = field(default_factory=list)
    """(time, path, what was served, User-Agent) of every request."""
    port: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    authorizations: list[str] = field(default_factory=list)
    """The Authorization header of every request that had one."""

    @property
    def template(self) -> str:
        return f"http://127.0.0.1:{self.port}/{{z}}/{{x}}/{{y}}.png"

    def served(self, path: str) -> list[tuple[float, str]]:
        return [(t, what) for t, p, what, _ in self.log if p == path]


DRIP_INTERVAL_S = 0.25
HOSTILE_LIMIT_S = 10.0
"""A dripping answer stops after this long, and an endless body after 64 MiB, so a client
without its own limits fails in bounded time instead of hanging the test run."""
GZIP_BOMB_BYTES = 64 * 1024 * 1024
"""What the gzip bomb inflates to: 8 times the 8 MiB cap of a tile (its body is ~64 KB)."""


@functools.cache
def gzip_bomb() -> bytes:
    return gzip.compress(bytes(GZIP_BOMB_BYTES), compresslevel=9)


def _drip(handler: BaseHTTPRequestHandler, data: bytes) -> None:
    """Send ``data`` a byte every DRIP_INTERVAL_S, for at most HOSTILE_LIMIT_S."""
    end = time.monotonic() + HOSTILE_LIMIT_S
    for i in range(len(data)):
        if time.monotonic() > end:
            return
        handler.wfile.write(data[i : i + 1])
        handler.wfile.flush()
        time.sleep(DRIP_INTERVAL_S)


def _hostile(handler: BaseHTTPRequestHandler, fault: str, body: bytes) -> bool:
    """Serve one of the hostile answers; False if ``fault`` is not one of them."""
    if fault in ("redirect", "redirect_file"):
        handler.send_response(302)
        handler.send_header(
            "Location", handler.path if fault == "redirect" else "file:///etc/passwd"
        )
        handler.send_header("Content-Length", "0")
        handler.end_headers()
    elif fault == "gzip_bomb" or fault == "gzip":
        payload = gzip_bomb() if fault == "gzip_bomb" else gzip.compress(body)
        handler.send_response(200)
        handler.send_header("Content-Type", "image/png")
        handler.send_header("Content-Encoding", "gzip")
        handler.send_header("Content-Length", str(len(payload)))
        handler.end_headers()
        handler.wfile.write(payload)
    elif fault == "slow_headers":
        handler.wfile.write(b"HTTP/1.0 200 OK\r\n")
        _drip(handler, b"X-Slow: " + b"a" * 10_000)
    elif fault in ("drip", "huge", "endless"):
        handler.send_response(200)
        handler.send_header("Content-Type", "image/png")
        if fault != "endless":
            handler.send_header("Content-Length", str(len(body) if fault == "drip" else 10**10))
        handler.end_headers()
        if fault == "drip":
            _drip(handler, body)
        else:
            for _ in range(64):
                handler.wfile.write(bytes(1 << 20))
    else:
        return False
    return True


def _handler(server: TileServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, format: str, *args: object) -> None:  # quiet
            pass

        def _send(
            self, status: int, body: bytes, ctype: str, headers: dict[str, str] | None = None
        ) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            for key, value in (headers or {}).items():
                self.send_header(key, value)
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            # /{z}/{x}/{y}.png, also after a subdomain folder and with an @2x suffix
            path = self.path.split("?")[0].removesuffix(".png").removesuffix("@2x")
            parts = path.strip("/").split("/")[-3:]
            try:
                z, x, y = (int(p) for p in parts)
                tile: Tile | None = Tile(x, y, z)
            except (ValueError, Exception):
                tile = None
            with server.lock:
                key = (tile.z, tile.x, tile.y) if tile else None
                queue = server.faults.get(key, []) if key else []
                fault = server.always or (queue.pop(0) if queue else None)
                if self.headers.get("Authorization"):
                    server.authorizations.append(self.headers["Authorization"])
                server.log.append(
                    (
                        time.monotonic(),
                        self.path,
                        fault or "tile",
                        self.headers.get("User-Agent", ""),
                    )
                )
            if fault == "429":
                self._send(429, b"slow down", "text/plain", {"Retry-After": "1"})
            elif fault == "500":
                self._send(500, b"oops", "text/plain")
            elif fault == "503":
                self._send(503, b"busy", "text/plain")
            elif fault == "refuse":
                self._send(403, b"forbidden", "text/plain")
            elif fault == "drop":
                self.close_connection = True  # no response at all
            elif fault == "truncated_jpeg":
                assert tile is not None
                array = np.asarray(Image.open(io.BytesIO(server.tiles[tile])).convert("RGB"))
                jpeg = encode(array, "JPEG")
                self._send(200, jpeg[: len(jpeg) // 2], "image/jpeg")
            elif fault == "html":
                self._send(200, b"<html><body>Service unavailable</body></html>", "text/html")
            elif fault is not None and tile is not None:
                with contextlib.suppress(OSError):  # the client hangs up on hostile answers
                    if not _hostile(self, fault, server.tiles.get(tile, b"")):
                        raise AssertionError(f"unknown fault {fault}")
            elif tile is None or tile not in server.tiles:
                self._send(404, b"no such tile", "text/plain")
            else:
                self._send(200, server.tiles[tile], "image/png")

    return Handler


@contextlib.contextmanager
def serve(tiles: dict[Tile, bytes]) -> Iterator[TileServer]:
    """Run a tile server on a free loopback port for the ``with`` block."""
    state = TileServer(tiles)
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(state))
    httpd.daemon_threads = True
    state.port = httpd.server_address[1]
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield state
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(5)


@pytest.fixture
def tile_server() -> Iterator[TileServer]:
    """A running server holding BLOCK x BLOCK tiles of :func:`source_image`."""
    with serve(cut_tiles(source_image())) as state:
        yield state


@pytest.fixture
def tile_folder(tmp_path: Path) -> Path:
    """The served tiles as a Z/X/Y.png folder."""
    root = tmp_path / "tiles"
    for tile, data in cut_tiles(source_image()).items():
        path = root / str(tile.z) / str(tile.x) / f"{tile.y}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root
