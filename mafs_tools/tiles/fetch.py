"""One bounded HTTP GET of a tile (requests, streamed).

* **A total deadline** per request: connecting, every redirect, the headers and the whole
  body. requests' own ``timeout`` bounds each socket read only, so a server sending one byte
  a second never trips it; here a timer shuts the request's socket down when the deadline
  passes, which ends any read blocked on it (the TLS handshake is bounded per read only).
* **Redirects** are followed by hand: at most ``max_redirects``, to ``http``/``https`` only.
* **A byte cap** on the body as sent and as decoded: a declared ``Content-Length`` over the
  cap is refused before reading, and gzip/deflate bodies are inflated here, under the cap,
  so a gzip bomb stops at the cap.

Every failure is a :class:`FetchFailure` whose message never holds the URL (it may carry
credentials or an API key) and which says whether trying again may help.
"""

from __future__ import annotations

import contextlib
import functools
import socket
import threading
import time
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import urljoin, urlsplit

from mafs_tools.tiles.tileimage import MAX_TILE_BYTES

if TYPE_CHECKING:
    import requests

REDIRECTS = (301, 302, 303, 307, 308)
ACCEPT_ENCODING = "gzip, deflate"
"""The only transfer encodings asked for, and the only ones decoded."""
_CHUNK = 64 * 1024
_ERROR_BODY_BYTES = 64 * 1024
"""Bodies of redirects and errors are read up to this much (so the connection is kept)."""


class FetchFailure(Exception):
    """A request that gave no usable answer; ``retry``: whether another attempt may help."""

    def __init__(self, reason: str, retry: bool) -> None:
        super().__init__(reason)
        self.reason = reason
        self.retry = retry


@dataclass(frozen=True)
class FetchLimits:
    """Bounds of one request: ``timeout_s`` in seconds for the whole exchange, bytes of
    the body, redirects followed."""

    timeout_s: float = 20.0
    max_bytes: int = MAX_TILE_BYTES
    max_redirects: int = 5


@dataclass(frozen=True)
class Fetched:
    """A final (not redirect) answer: status, headers and the decoded body."""

    status: int
    headers: Mapping[str, str]
    body: bytes


# ----------------------------------------------------------------------------- deadline

_active = threading.local()


class _Deadline:
    """A request's total time limit. The socket that carries the request registers itself
    (:func:`_watched_pools`); when the limit passes it is shut down."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.end = time.monotonic() + seconds
        self.expired = False
        self._socket: socket.socket | None = None
        self._lock = threading.Lock()
        self._timer = threading.Timer(seconds, self._expire)
        self._timer.daemon = True

    def __enter__(self) -> _Deadline:
        _active.deadline = self
        self._timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._timer.cancel()
        _active.deadline = None

    def remaining_s(self) -> float:
        """Seconds left (at least a millisecond, so a socket timeout is never 0)."""
        return max(self.end - time.monotonic(), 0.001)

    def watch(self, sock: socket.socket) -> None:
        with self._lock:
            self._socket = sock
            expired = self.expired
        if expired:
            self._shut(sock)

    def _expire(self) -> None:
        with self._lock:
            self.expired = True
            sock = self._socket
        if sock is not None:
            self._shut(sock)

    @staticmethod
    def _shut(sock: socket.socket) -> None:
        # The plain socket's shutdown, also under TLS: it ends a blocked read at once. (A
        # closed socket has no descriptor any more: its shutdown fails, harmlessly.)
        with contextlib.suppress(OSError):
            socket.socket.shutdown(sock, socket.SHUT_RDWR)


def _watch(connection: Any) -> None:
    """Register the socket of a urllib3 connection with this thread's deadline (the socket,
    not the connection: http.client hands it over to the response of a closing answer)."""
    deadline = getattr(_active, "deadline", None)
    sock = getattr(connection, "sock", None)
    if deadline is not None and sock is not None:
        deadline.watch(sock)


@functools.cache
def _watched_pools() -> dict[str, type]:
    """urllib3 connection pools whose connections register their socket with the thread's
    deadline when they connect and each time they carry a request."""
    from urllib3.connection import HTTPConnection, HTTPSConnection
    from urllib3.connectionpool import HTTPConnectionPool, HTTPSConnectionPool

    def watched(base: Any) -> Any:
        class Watched(base):
            def connect(self) -> None:
                super().connect()
                _watch(self)

            def request(self, *args: Any, **kwargs: Any) -> None:
                _watch(self)
                super().request(*args, **kwargs)

        return Watched

    class WatchedHTTPPool(HTTPConnectionPool):
        ConnectionCls = watched(HTTPConnection)

    class WatchedHTTPSPool(HTTPSConnectionPool):
        ConnectionCls = watched(HTTPSConnection)

    return {"http": WatchedHTTPPool, "https": WatchedHTTPSPool}


def new_session(user_agent: str) -> requests.Session:
    """A session of one keep-alive connection per host whose requests :func:`fetch` can
    bound in total time (also through an HTTP proxy; a SOCKS proxy keeps per-read
    timeouts only); no retries of its own."""
    import requests
    from requests.adapters import HTTPAdapter

    class DeadlineAdapter(HTTPAdapter):
        def init_poolmanager(self, *args: Any, **kwargs: Any) -> None:
            super().init_poolmanager(*args, **kwargs)
            self.poolmanager.pool_classes_by_scheme = _watched_pools()

        def proxy_manager_for(self, proxy: str, **kwargs: Any) -> Any:
            manager = super().proxy_manager_for(proxy, **kwargs)
            if not proxy.lower().startswith("socks"):
                manager.pool_classes_by_scheme = _watched_pools()
            return manager

    session = requests.Session()
    adapter = DeadlineAdapter(max_retries=0, pool_connections=1, pool_maxsize=1)
    session.mount("http://", adapter)
    session.mount("https://", adapter)
    session.headers["User-Agent"] = user_agent
    session.headers["Accept-Encoding"] = ACCEPT_ENCODING
    return session


# ----------------------------------------------------------------------------- body


class _Inflater:
    """Decodes a body's ``Content-Encoding`` (identity, gzip, deflate) under a byte cap."""

    def __init__(self, encoding: str, cap: int) -> None:
        encoding = encoding.strip().lower()
        if encoding not in ("", "identity", "gzip", "x-gzip", "deflate"):
            raise FetchFailure(f"unsupported Content-Encoding {encoding[:40]!r}", retry=False)
        # wbits 32 + 15: a gzip or zlib header, told apart by the decoder.
        self._zlib = None if encoding in ("", "identity") else zlib.decompressobj(32 + 15)
        self.cap = cap
        self.size = 0
        self._parts: list[bytes] = []

    def feed(self, data: bytes) -> None:
        room = self.cap - self.size
        if self._zlib is not None:
            try:
                data = self._zlib.decompress(data, room + 1)
            except zlib.error:
                raise FetchFailure("the compressed body does not inflate", retry=True) from None
        self.size += len(data)
        if self.size > self.cap:
            what = "inflates to" if self._zlib is not None else "is"
            raise FetchFailure(
                f"the body {what} over {self.cap:,} bytes (the cap of a tile)", retry=False
            )
        self._parts.append(data)

    def body(self) -> bytes:
        if self._zlib is not None and not self._zlib.eof:
            raise FetchFailure("the compressed body ends early", retry=True)
        return b"".join(self._parts)


def _chunks(response: requests.Response) -> Iterator[bytes]:
    """The raw (still encoded) body, a chunk at a time."""
    from urllib3.exceptions import HTTPError as Urllib3Error

    try:
        while chunk := response.raw.read(_CHUNK, decode_content=False):
            yield chunk
    except (Urllib3Error, OSError):
        raise FetchFailure("the connection broke during the body", retry=True) from None


def _read_body(response: requests.Response, cap: int) -> bytes:
    declared = response.headers.get("Content-Length", "").strip()
    if declared.isdigit() and int(declared) > cap:
        raise FetchFailure(
            f"the body declares {int(declared):,} bytes, over the {cap:,}-byte cap of a tile",
            retry=False,
        )
    inflater = _Inflater(response.headers.get("Content-Encoding", ""), cap)
    raw = 0
    for chunk in _chunks(response):
        raw += len(chunk)
        if raw > cap:
            raise FetchFailure(f"the body is over {cap:,} bytes (the cap of a tile)", retry=False)
        inflater.feed(chunk)
    return inflater.body()


# ----------------------------------------------------------------------------- request


def _next_url(url: str, location: str | None) -> str:
    if not location:
        raise FetchFailure("a redirect without a Location", retry=False)
    try:
        target = urljoin(url, location.strip())
        scheme = urlsplit(target).scheme.lower()
    except ValueError:
        raise FetchFailure("redirected to an invalid URL", retry=False) from None
    if scheme not in ("http", "https"):
        raise FetchFailure(
            f"redirected to a {scheme or 'relative'}: URL (only http and https are followed)",
            retry=False,
        )
    return target


def _exchange(session: requests.Session, url: str, deadline: _Deadline, cap: int) -> Fetched:
    """One request and its answer, body read (bodies other than 200 up to a small cap)."""
    import requests

    remaining = deadline.remaining_s()
    try:
        with session.get(
            url, stream=True, allow_redirects=False, timeout=(remaining, remaining)
        ) as response:
            limit = cap if response.status_code == 200 else _ERROR_BODY_BYTES
            try:
                body = _read_body(response, limit)
            except FetchFailure:
                if response.status_code == 200:
                    raise
                body = b""  # an error page too long to keep: its status is what counts
            return Fetched(response.status_code, response.headers, body)
    except requests.Timeout:
        raise FetchFailure(f"timed out after {deadline.seconds:g} s", retry=True) from None
    except (requests.exceptions.InvalidURL, requests.exceptions.InvalidSchema) as exc:
        raise FetchFailure(f"not a valid URL ({type(exc).__name__})", retry=False) from None
    except requests.RequestException as exc:
        raise FetchFailure(f"connection failed ({type(exc).__name__})", retry=True) from None


def fetch(session: requests.Session, url: str, limits: FetchLimits) -> Fetched:
    """GET ``url`` within ``limits``: the final answer (any status but a redirect), or a
    :class:`FetchFailure`."""
    with _Deadline(limits.timeout_s) as deadline:
        try:
            for _ in range(limits.max_redirects + 1):
                answer = _exchange(session, url, deadline, limits.max_bytes)
                if deadline.expired:  # the body may have been cut short by the shutdown
                    raise FetchFailure("deadline", retry=True)
                if answer.status not in REDIRECTS:
                    return answer
                url = _next_url(url, answer.headers.get("Location"))
        except FetchFailure as failure:
            if deadline.expired:
                raise FetchFailure(
                    f"took longer than {limits.timeout_s:g} s (the total limit per request)",
                    retry=True,
                ) from None
            raise failure from None
    raise FetchFailure(f"redirected more than {limits.max_redirects} times", retry=False)
