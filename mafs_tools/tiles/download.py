"""Fetching XYZ tiles over HTTP into an on-disk cache (requests).

* Bounded concurrency: ``concurrency`` worker threads, one ``requests.Session`` each.
* Retries with exponential back-off on timeouts, dropped connections, 429 and 5xx, and on
  bodies that do not decode as an image; ``Retry-After`` is honoured (capped).
* 404/204 mean "the server has no such tile" and other 4xx "refused": neither is retried.
* Only bodies that fully decode as an image enter the cache, and they are written
  atomically, so a truncated body or an HTML error page never looks like a tile.
* A rerun reads what the cache holds and fetches only the rest.
"""

from __future__ import annotations

import email.utils
import io
import math
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mafs_tools import __version__
from mafs_tools.dataset.atomic import atomic_write_bytes
from mafs_tools.errors import ConfigError
from mafs_tools.geo import TILE_SIZE_PX, Tile
from mafs_tools.tiles.sources import TILE_SUFFIXES, FolderSource, UrlTemplate

if TYPE_CHECKING:
    import requests

DEFAULT_USER_AGENT = f"mafs/{__version__} (UAV localisation toolkit; tile download)"


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently a tile is retried.

    The wait before retry ``k`` (0-based) is ``backoff_base_s * 2**k`` capped at
    ``backoff_max_s``, or the server's ``Retry-After`` capped at ``retry_after_max_s``.
    """

    attempts: int = 5
    backoff_base_s: float = 0.5
    backoff_max_s: float = 30.0
    retry_after_max_s: float = 60.0
    timeout_s: float = 20.0

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ConfigError(f"retry attempts must be >= 1, got {self.attempts}")
        for name in ("backoff_base_s", "backoff_max_s", "retry_after_max_s", "timeout_s"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value}")

    def backoff_s(self, retry: int) -> float:
        return float(min(self.backoff_base_s * 2.0**retry, self.backoff_max_s))


@dataclass(frozen=True)
class DownloadConfig:
    concurrency: int = 8
    user_agent: str = DEFAULT_USER_AGENT
    retry: RetryPolicy = field(default_factory=RetryPolicy)
    give_up_after: int = 32
    """Stop asking once this many tiles in a row failed every attempt (a server that
    refuses everything); the rest are reported missing as not tried."""

    def __post_init__(self) -> None:
        if not 1 <= self.concurrency <= 64:
            raise ConfigError(f"concurrency must be in 1..64, got {self.concurrency}")
        if not self.user_agent.strip():
            raise ConfigError("the User-Agent must not be empty")


def tile_image_format(data: bytes) -> str | None:
    """The file suffix (``.png``, ``.jpg``, ``.webp``) of bytes that fully decode as a
    256 x 256 image, else ``None`` (truncated, HTML, wrong size)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            fmt = image.format
            image.load()
            if image.size != (TILE_SIZE_PX, TILE_SIZE_PX):
                return None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return None
    return {"PNG": ".png", "JPEG": ".jpg", "WEBP": ".webp"}.get(fmt or "")


class TileCache(FolderSource):
    """An on-disk tile cache in the ``Z/X/Y.<ext>`` folder layout (readable as a source)."""

    def put(self, tile: Tile, data: bytes, suffix: str) -> Path:
        if suffix not in TILE_SUFFIXES:
            raise ValueError(f"unsupported tile suffix {suffix}")
        return atomic_write_bytes(self.root / str(tile.z) / str(tile.x) / f"{tile.y}{suffix}", data)


@dataclass
class DownloadReport:
    """What a download did: tiles found in the cache, fetched, and still missing (why)."""

    cached: int = 0
    fetched: int = 0
    missing: dict[Tile, str] = field(default_factory=dict)


def _retry_after_s(value: str | None) -> float | None:
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


class TileDownloader:
    """Fetch tiles of a URL template into a :class:`TileCache`."""

    def __init__(self, template: UrlTemplate, cache: TileCache, config: DownloadConfig) -> None:
        self.template = template
        self.cache = cache
        self.config = config
        self._local = threading.local()
        self._lock = threading.Lock()
        self._failures_in_a_row = 0

    def _session(self) -> requests.Session:
        import requests
        from requests.adapters import HTTPAdapter

        session = getattr(self._local, "session", None)
        if session is None:
            session = requests.Session()
            adapter = HTTPAdapter(max_retries=0, pool_connections=1, pool_maxsize=1)
            session.mount("http://", adapter)
            session.mount("https://", adapter)
            session.headers["User-Agent"] = self.config.user_agent
            self._local.session = session
        return session

    def fetch(self, tile: Tile) -> str | None:
        """Fetch one tile into the cache; ``None`` on success, else why it failed."""
        import requests

        if self._failures_in_a_row >= self.config.give_up_after:
            return "not tried: the server failed every tile before it"
        policy = self.config.retry
        url = self.template.url(tile)
        session = self._session()
        reason = "no attempt"
        for attempt in range(policy.attempts):
            wait: float | None = None
            try:
                response = session.get(url, timeout=policy.timeout_s)
                status = response.status_code
                body = response.content
            except requests.Timeout:
                reason = f"timed out after {policy.timeout_s:g} s"
            except (requests.ConnectionError, requests.exceptions.ChunkedEncodingError) as exc:
                reason = f"connection failed ({type(exc).__name__})"
            else:
                if status == 200:
                    suffix = tile_image_format(body)
                    if suffix is not None:
                        self.cache.put(tile, body, suffix)
                        self._record(ok=True)
                        return None
                    kind = response.headers.get("Content-Type", "unknown type")
                    reason = (
                        f"HTTP 200 but the body ({len(body)} bytes, {kind}) is not a tile image"
                    )
                elif status in (204, 404):
                    self._record(ok=True)  # the server answers; it just has no such tile
                    return f"HTTP {status}: the server has no such tile"
                elif status == 429 or status >= 500:
                    reason = f"HTTP {status}"
                    after = _retry_after_s(response.headers.get("Retry-After"))
                    if after is not None:
                        wait = min(after, policy.retry_after_max_s)
                else:
                    self._record(ok=False)
                    return f"HTTP {status}: refused"
            if attempt + 1 < policy.attempts:
                time.sleep(policy.backoff_s(attempt) if wait is None else wait)
        self._record(ok=False)
        return f"{reason} ({policy.attempts} attempts)"

    def _record(self, ok: bool) -> None:
        with self._lock:
            self._failures_in_a_row = 0 if ok else self._failures_in_a_row + 1

    def download(self, tiles: Sequence[Tile], progress: bool = True) -> DownloadReport:
        """Make every tile of ``tiles`` present in the cache (those already there are kept)."""
        from tqdm import tqdm

        report = DownloadReport()
        todo = []
        for tile in tiles:
            if self.cache.path_of(tile) is not None:
                report.cached += 1
            else:
                todo.append(tile)
        bar = tqdm(
            total=len(todo), desc="download tiles", unit="tile", disable=not progress or not todo
        )
        with ThreadPoolExecutor(self.config.concurrency, thread_name_prefix="tile") as pool:
            futures = {pool.submit(self.fetch, tile): tile for tile in todo}
            for future in as_completed(futures):
                failure = future.result()
                if failure is None:
                    report.fetched += 1
                else:
                    report.missing[futures[future]] = failure
                bar.update(1)
        bar.close()
        return report
