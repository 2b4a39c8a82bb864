"""Fetching XYZ tiles over HTTP into an on-disk cache (requests).

* Bounded concurrency: ``concurrency`` worker threads, one ``requests.Session`` each.
* Every request is bounded (:mod:`mafs_tools.tiles.fetch`): a total deadline, a byte cap
  on the body as sent and as inflated, a few redirects to http(s) only.
* Retries with exponential back-off on timeouts, dropped connections, 429 and 5xx, and on
  bodies that do not decode as an image; ``Retry-After`` is honoured (capped).
* 404/204 mean "the server has no such tile" and other 4xx "refused": neither is retried,
  nor are bodies over the cap or redirect loops.
* Only bodies that fully decode as an image enter the cache, and they are written
  atomically with their SHA-256 beside them; a cached tile is used only when its bytes still
  match that hash, else it is fetched again. A rerun fetches only what is missing or bad.
"""

from __future__ import annotations

import email.utils
import hashlib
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
from mafs_tools.errors import ConfigError, TileError
from mafs_tools.geo import Tile
from mafs_tools.tiles.fetch import FetchFailure, FetchLimits, fetch, new_session
from mafs_tools.tiles.sources import TILE_SUFFIXES, FolderSource, UrlTemplate, read_capped
from mafs_tools.tiles.tileimage import TILE_SIZES, decode_tile, probe_tile

if TYPE_CHECKING:
    import requests

DEFAULT_USER_AGENT = f"mafs/{__version__} (UAV localisation toolkit; tile download)"
MAX_TIMEOUT_S = 3600.0
MAX_USER_AGENT_CHARS = 256


def check_user_agent(value: str) -> str:
    """``value`` if it can be sent as a User-Agent header: 1..256 visible ASCII characters
    or spaces (no CR/LF, so no header can be injected), else a ConfigError."""
    if not value.strip():
        raise ConfigError("the User-Agent must not be empty")
    if len(value) > MAX_USER_AGENT_CHARS:
        raise ConfigError(f"the User-Agent is {len(value)} characters, over {MAX_USER_AGENT_CHARS}")
    bad = sorted({c for c in value if not " " <= c <= "~"})
    if bad:
        shown = ", ".join(repr(c) for c in bad[:3])
        raise ConfigError(
            f"the User-Agent holds {shown}: only printable ASCII characters and spaces are allowed"
        )
    return value


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently a tile is retried.

    The wait before retry ``k`` (0-based) is ``backoff_base_s * 2**k`` capped at
    ``backoff_max_s``, or the server's ``Retry-After`` capped at ``retry_after_max_s``.
    ``timeout_s`` bounds each request in total (connecting, redirects, the whole body).
    """

    attempts: int = 5
    backoff_base_s: float = 0.5
    backoff_max_s: float = 30.0
    retry_after_max_s: float = 60.0
    timeout_s: float = 20.0

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ConfigError(f"retry attempts must be >= 1, got {self.attempts}")
        for name in ("backoff_base_s", "backoff_max_s", "retry_after_max_s"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value}")
        if not 0 < self.timeout_s <= MAX_TIMEOUT_S:
            raise ConfigError(
                f"timeout_s must be > 0 and at most {MAX_TIMEOUT_S:g} s, got {self.timeout_s}"
            )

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
    max_redirects: int = 5

    def __post_init__(self) -> None:
        if not 1 <= self.concurrency <= 64:
            raise ConfigError(f"concurrency must be in 1..64, got {self.concurrency}")
        check_user_agent(self.user_agent)
        if not 0 <= self.max_redirects <= 20:
            raise ConfigError(f"max_redirects must be in 0..20, got {self.max_redirects}")

    @property
    def limits(self) -> FetchLimits:
        return FetchLimits(timeout_s=self.retry.timeout_s, max_redirects=self.max_redirects)


HASH_SUFFIX = ".sha256"
"""A cached ``Y.<ext>`` has its SHA-256 (hex) in ``Y.<ext>.sha256`` beside it."""


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class TileCache(FolderSource):
    """An on-disk tile cache in the ``Z/X/Y.<ext>`` folder layout (readable as a folder
    source), each tile with the SHA-256 of its bytes beside it (``Y.<ext>.sha256``).

    :meth:`read` returns only bytes that still match their hash: a tile changed, replaced or
    truncated since mafs wrote it (or one written by another program) is a TileError naming
    the file, and :meth:`TileDownloader.download` fetches it again.
    """

    def _tile_path(self, tile: Tile, suffix: str) -> Path:
        return self.root / str(tile.z) / str(tile.x) / f"{tile.y}{suffix}"

    def put(self, tile: Tile, data: bytes, suffix: str) -> Path:
        """Store a tile's bytes and their hash (atomically; other formats of it removed)."""
        if suffix not in TILE_SUFFIXES:
            raise ValueError(f"unsupported tile suffix {suffix}")
        for other in TILE_SUFFIXES:
            if other != suffix:
                stale = self._tile_path(tile, other)
                stale.unlink(missing_ok=True)
                stale.with_name(stale.name + HASH_SUFFIX).unlink(missing_ok=True)
        path = self._tile_path(tile, suffix)
        atomic_write_bytes(path, data)
        atomic_write_bytes(path.with_name(path.name + HASH_SUFFIX), sha256_hex(data).encode())
        return path

    def read(self, tile: Tile) -> bytes | None:
        """The cached bytes of ``tile`` (``None``: not cached), checked against their hash."""
        path = self.path_of(tile)
        if path is None:
            return None
        data = read_capped(path)
        hash_path = path.with_name(path.name + HASH_SUFFIX)
        try:
            expected = read_capped(hash_path, 128).decode("ascii", "replace").strip()
        except (OSError, TileError):
            raise TileError(
                f"the cached copy {path} has no readable {hash_path.name} (not written by "
                "this mafs)"
            ) from None
        if sha256_hex(data) != expected.lower():
            raise TileError(
                f"the cached copy {path} does not match its SHA-256 (changed since mafs fetched it)"
            )
        return data

    def verified(self, tile: Tile, sizes: tuple[int, ...] = TILE_SIZES) -> bool:
        """Whether a good copy of ``tile`` is cached; a TileError naming the file when a
        copy is there but fails its hash or is not a tile image of one of ``sizes`` px."""
        data = self.read(tile)
        if data is None:
            return False
        try:
            probe_tile(data, sizes)
        except TileError as exc:
            raise TileError(f"the cached copy {self.path_of(tile)} {exc}") from None
        return True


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


def _printable(text: str, limit: int = 60) -> str:
    """Server-sent text fit for a one-line message."""
    return "".join(c if c.isprintable() else "?" for c in text[:limit])


@dataclass(frozen=True)
class _Outcome:
    """One attempt: ``reason`` None on success, else why it failed and whether to retry
    (after ``wait_s`` when the server said how long); ``answered``: the server works."""

    reason: str | None
    retry: bool = False
    wait_s: float | None = None
    answered: bool = False


class TileDownloader:
    """Fetch tiles of a URL template into a :class:`TileCache`; ``tile_sizes``: the sizes
    (px) a tile may have (the one given, or any of :data:`TILE_SIZES` to detect it)."""

    def __init__(
        self,
        template: UrlTemplate,
        cache: TileCache,
        config: DownloadConfig,
        tile_sizes: tuple[int, ...] = TILE_SIZES,
    ) -> None:
        self.template = template
        self.cache = cache
        self.config = config
        self.tile_sizes = tile_sizes
        self._local = threading.local()
        self._lock = threading.Lock()
        self._failures_in_a_row = 0

    def _session(self) -> requests.Session:
        session = getattr(self._local, "session", None)
        if session is None:
            session = new_session(self.config.user_agent)
            self._local.session = session
        return session

    def _attempt(self, tile: Tile, url: str) -> _Outcome:
        try:
            answer = fetch(self._session(), url, self.config.limits)
        except FetchFailure as failure:
            return _Outcome(failure.reason, retry=failure.retry)
        status = answer.status
        if status == 200:
            try:
                header = probe_tile(answer.body, self.tile_sizes)
                decode_tile(answer.body, self.tile_sizes)
            except TileError as exc:
                kind = _printable(answer.headers.get("Content-Type", "unknown type"))
                return _Outcome(f"HTTP 200 but the body ({kind}) {exc}", retry=True)
            self.cache.put(tile, answer.body, header.suffix)
            return _Outcome(None, answered=True)
        if status in (204, 404):
            return _Outcome(f"HTTP {status}: the server has no such tile", answered=True)
        if status == 429 or status >= 500:
            after = _retry_after_s(answer.headers.get("Retry-After"))
            wait = None if after is None else min(after, self.config.retry.retry_after_max_s)
            return _Outcome(f"HTTP {status}", retry=True, wait_s=wait)
        return _Outcome(f"HTTP {status}: refused")

    def fetch(self, tile: Tile) -> str | None:
        """Fetch one tile into the cache; ``None`` on success, else why it failed."""
        if self._failures_in_a_row >= self.config.give_up_after:
            return "not tried: the server failed every tile before it"
        policy = self.config.retry
        url = self.template.url(tile)
        for attempt in range(policy.attempts):
            outcome = self._attempt(tile, url)
            if outcome.reason is None or not outcome.retry:
                self._record(ok=outcome.answered)
                return outcome.reason
            if attempt + 1 < policy.attempts:
                wait = outcome.wait_s
                time.sleep(policy.backoff_s(attempt) if wait is None else wait)
        self._record(ok=False)
        return f"{outcome.reason} ({policy.attempts} attempts)"

    def _record(self, ok: bool) -> None:
        with self._lock:
            self._failures_in_a_row = 0 if ok else self._failures_in_a_row + 1

    def _todo(self, tiles: Sequence[Tile], report: DownloadReport) -> dict[Tile, str | None]:
        """The tiles to fetch, each with why its cached copy failed its check (or None)."""
        todo: dict[Tile, str | None] = {}
        for tile in tiles:
            try:
                if self.cache.verified(tile, self.tile_sizes):
                    report.cached += 1
                    continue
                todo[tile] = None
            except TileError as exc:
                todo[tile] = str(exc)
        return todo

    def download(self, tiles: Sequence[Tile], progress: bool = True) -> DownloadReport:
        """Make every tile of ``tiles`` present and good in the cache: good cached copies
        are kept, the others fetched. A tile whose bad cached copy could not be fetched
        again names that file in its reason."""
        from tqdm import tqdm

        report = DownloadReport()
        todo = self._todo(tiles, report)
        bar = tqdm(
            total=len(todo), desc="download tiles", unit="tile", disable=not progress or not todo
        )
        with ThreadPoolExecutor(self.config.concurrency, thread_name_prefix="tile") as pool:
            futures = {pool.submit(self.fetch, tile): tile for tile in todo}
            for future in as_completed(futures):
                tile = futures[future]
                failure = future.result()
                if failure is None:
                    report.fetched += 1
                else:
                    bad_copy = todo[tile]
                    report.missing[tile] = (
                        failure
                        if bad_copy is None
                        else (f"{failure}; {bad_copy}: delete it, or rerun when the server answers")
                    )
                bar.update(1)
        bar.close()
        return report
