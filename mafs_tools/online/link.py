"""Links of ``mafs run`` that a loss does not end: the back-off between two attempts to
reopen a lost source, and a MAVLink connection reopened in the background with it.

A link is lost when reading or writing it fails (a serial adapter unplugged, a TCP peer
such as SITL restarted) or, for telemetry, when it is silent; each loss is reported
(a warning naming the link), the connection is closed and reopened in a background
thread after 1, 2, 4 ... :data:`MAX_BACKOFF_S` seconds until it opens again. What is
sent meanwhile is dropped and counted, never queued; the loop never waits for a link.
An autopilot that stops sending its HEARTBEAT on a link is reported too
(:class:`HeartbeatWatch`): telemetry may still come (a router, a replay), but the
autopilot itself is not heard.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

from mafs_tools.errors import InputError

_log = logging.getLogger(__name__)

FIRST_BACKOFF_S = 1.0
"""Wait before the first attempt to reopen a lost link, seconds."""
MAX_BACKOFF_S = 30.0
"""Longest wait between two attempts to reopen a lost link or stream, seconds."""
HEARTBEAT_TIMEOUT_S = 3.0
"""An autopilot whose HEARTBEAT (1 Hz) has not been heard for longer than this is
reported missing, seconds."""


class Backoff:
    """Waits of 1, 2, 4 ... ``max_s`` seconds between attempts, back to 1 after a success."""

    def __init__(self, first_s: float = FIRST_BACKOFF_S, max_s: float = MAX_BACKOFF_S) -> None:
        self.first_s, self.max_s = first_s, max_s
        self._next_s = first_s

    def next_s(self) -> float:
        """The wait before the next attempt, seconds (each call doubles the one after)."""
        wait = self._next_s
        self._next_s = min(self._next_s * 2, self.max_s)
        return wait

    def reset(self) -> None:
        self._next_s = self.first_s


class HeartbeatWatch:
    """Whether a link's autopilot is heard: :meth:`beat` at each of its HEARTBEATs,
    :meth:`check` often. A spell of more than ``timeout_s`` without one (from ``start_s``,
    ``time.monotonic()`` seconds, before the first) is reported once as a warning naming
    the link (``name``), its end as a notice; ``gaps`` counts the spells and
    ``longest_gap_s`` holds the longest (one still going counts up to the last check)."""

    def __init__(self, name: str, start_s: float, timeout_s: float = HEARTBEAT_TIMEOUT_S) -> None:
        self.name, self.timeout_s = name, timeout_s
        self.last_s = start_s
        self.heard = False
        """Whether any HEARTBEAT came."""
        self.gaps = 0
        self.longest_gap_s = 0.0
        self._missing = False

    def beat(self, now_s: float) -> None:
        if self._missing:
            _log.warning("%s: autopilot HEARTBEAT back after %.1f s", self.name,
                         now_s - self.last_s)  # fmt: skip
            self.longest_gap_s = max(self.longest_gap_s, now_s - self.last_s)
            self._missing = False
        self.last_s, self.heard = now_s, True

    def check(self, now_s: float) -> None:
        gap = now_s - self.last_s
        if gap > self.timeout_s and not self._missing:
            self._missing = True
            self.gaps += 1
            heard = "has not been heard" if self.heard else "not heard yet"
            _log.warning("%s: autopilot HEARTBEAT %s for %.1f s", self.name, heard, gap)
        if self._missing:
            self.longest_gap_s = max(self.longest_gap_s, gap)


def _lost(kind: str) -> Any:
    def raise_lost() -> None:
        raise ConnectionResetError(f"{kind} on the TCP link")

    return raise_lost


def _raising_write(port: Any) -> Any:
    def write(data: bytes) -> int:
        return int(port.write(bytes(data)))  # a device gone raises (SerialException: OSError)

    return write


def open_mavlink(url: str, **options: Any) -> Any:
    """A pymavlink connection (``udpin:``/``udpout:``/``tcp:HOST:PORT``/a serial device),
    tried once, that speaks MAVLink 2 (the extension fields: ``GPS_INPUT.yaw``, the
    ``VISION_POSITION_ESTIMATE`` covariance; it reads MAVLink 1 as well). A TCP peer that
    closes raises :class:`ConnectionResetError`, and a serial device that fails to write
    raises (pymavlink would print and carry on with a dead socket or port)."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    link = mavutil.mavlink_connection(url, retries=0, **options)
    # as pymavlink itself switches a link that hears MAVLink 2, without its global state
    link.mav = mavlink2.MAVLink(link, srcSystem=link.source_system,
                                srcComponent=link.source_component)  # fmt: skip
    link.mav.robust_parsing = True
    link.WIRE_PROTOCOL_VERSION = mavlink2.WIRE_PROTOCOL_VERSION
    if hasattr(link, "handle_eof"):  # tcp: pymavlink's hooks for a closed peer
        link.handle_eof = _lost("EOF")
        link.handle_disconnect = _lost("reset")
    if isinstance(link, mavutil.mavserial):  # pymavlink would print and carry on
        link.write = _raising_write(link.port)
    return link


class MavlinkLink:
    """A MAVLink connection to ``url`` that :meth:`lost` closes and a background thread
    reopens with :class:`Backoff` (``option``: the command-line option that named it,
    for messages). The first opening happens here: a link that cannot be opened at the
    start is refused (:class:`InputError`)."""

    def __init__(self, url: str, option: str, **options: Any) -> None:
        self.url, self.option, self._options = url, option, options
        try:
            self._link: Any = open_mavlink(url, **options)
        except (OSError, ValueError) as exc:
            raise InputError(f"{option} {url}: cannot open ({exc})") from None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._backoff = Backoff()
        self._reopener: threading.Thread | None = None
        self.losses = 0
        """How many times the link was lost."""
        self.reopened = 0
        """How many times it was opened again."""

    @property
    def connection(self) -> Any:
        """The open pymavlink connection, or None while the link is down."""
        with self._lock:
            return self._link

    def ok(self) -> None:
        """The link carried a message: the next loss starts the back-off afresh."""
        self._backoff.reset()

    def lost(self, reason: str) -> None:
        """Report the loss, close the connection and reopen it in the background."""
        with self._lock:
            link, self._link = self._link, None
            if link is None or self._closed.is_set():
                return
            self.losses += 1
            wait = self._backoff.next_s()
            _log.warning("%s %s: link lost (%s); reopening in %.0f s",
                         self.option, self.url, reason, wait)  # fmt: skip
            self._reopener = threading.Thread(target=self._reopen, args=(wait,), daemon=True)
            self._reopener.start()
        _close_quietly(link)

    def _reopen(self, wait: float) -> None:
        while not self._closed.wait(wait):
            try:
                link = open_mavlink(self.url, **self._options)
            except (OSError, ValueError) as exc:
                wait = self._backoff.next_s()
                _log.warning("%s %s: cannot reopen (%s); next try in %.0f s",
                             self.option, self.url, exc, wait)  # fmt: skip
                continue
            with self._lock:
                if self._closed.is_set():
                    _close_quietly(link)
                    return
                self._link = link
                self.reopened += 1
            _log.warning("%s %s: link open again", self.option, self.url)
            return

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            link, self._link = self._link, None
            reopener = self._reopener
        if reopener is not None:
            reopener.join(timeout=2)
        _close_quietly(link)


def _close_quietly(link: Any) -> None:
    if link is not None:
        with contextlib.suppress(OSError):
            link.close()
