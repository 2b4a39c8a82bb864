"""MAVLink telemetry in: the autopilot's messages as the odometry, height and heading of
``mafs run`` (:class:`MavlinkMotion`).

Messages read, and which one wins when several arrive (first listed first; a step uses
the first source whose samples span both of its frames, so it never mixes two origins):

- horizontal step: ``LOCAL_POSITION_NED`` (x north, y east, metres: the autopilot's local
  frame), then ``GLOBAL_POSITION_INT`` (lat/lon deltas about its first fix, as the offline
  odometry reads a telemetry's positions);
- height (its change between frames is the step's ``dalt_m``, as a telemetry's
  ``alt_m``): ``ALTITUDE.altitude_relative``, ``GLOBAL_POSITION_INT.relative_alt`` (the
  barometric height above home), ``LOCAL_POSITION_NED`` (-z), ``VFR_HUD.alt``;
- heading (the step's turn and each frame's compass yaw prior, ``localize.yaw_prior_deg``):
  ``ATTITUDE.yaw``, ``GLOBAL_POSITION_INT.hdg``, ``VFR_HUD.heading``.

Messages stamped with ``time_boot_ms`` (or ``ALTITUDE``'s boot-time ``time_usec``) are
placed at that time; ``VFR_HUD``, which has none, at the last stamped message's time plus
the time since it arrived.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

from localization.motion import Odometry
from localization.online import CapturedFrame
from mafs_tools.errors import InputError
from mafs_tools.geo import local_offsets_m
from mafs_tools.online.link import MavlinkLink
from mafs_tools.online.motion import TrackMotion

HORIZONTAL_SOURCES = ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
HEIGHT_SOURCES = ("ALTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD")
HEADING_SOURCES = ("ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD")
TELEMETRY_MESSAGES = sorted({*HORIZONTAL_SOURCES, *HEIGHT_SOURCES, *HEADING_SOURCES})
UNKNOWN_HDG = 65535
"""``GLOBAL_POSITION_INT.hdg`` when the autopilot does not know its heading."""
UNIX_USEC_AFTER = 10**15
"""A ``time_usec`` above this (about 31 years) is Unix time, not time since boot."""


@dataclass(frozen=True)
class Reading:
    """What one telemetry message says (None: it says nothing of that quantity).

    ``boot_s``: the autopilot's time since boot, seconds (None: the message has none);
    ``north_m``/``east_m``: local position; ``lat``/``lon``: degrees WGS 84; ``height_m``:
    metres, up; ``heading_deg``: degrees clockwise from north."""

    source: str
    boot_s: float | None
    north_m: float | None = None
    east_m: float | None = None
    lat: float | None = None
    lon: float | None = None
    height_m: float | None = None
    heading_deg: float | None = None


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def telemetry_reading(message: Any) -> Reading | None:
    """The :class:`Reading` of a pymavlink message (None: not a telemetry message)."""
    kind = message.get_type()
    if kind == "LOCAL_POSITION_NED":
        return Reading(kind, message.time_boot_ms / 1000.0, north_m=_finite(message.x),
                       east_m=_finite(message.y), height_m=_finite(-message.z))  # fmt: skip
    if kind == "ATTITUDE":
        return Reading(kind, message.time_boot_ms / 1000.0,
                       heading_deg=_finite(math.degrees(message.yaw)))  # fmt: skip
    if kind == "GLOBAL_POSITION_INT":
        known = message.lat != 0 or message.lon != 0  # 0, 0: no position yet
        return Reading(
            kind, message.time_boot_ms / 1000.0,
            lat=message.lat * 1e-7 if known else None, lon=message.lon * 1e-7 if known else None,
            height_m=message.relative_alt / 1000.0,
            heading_deg=message.hdg / 100.0 if message.hdg != UNKNOWN_HDG else None,
        )  # fmt: skip
    if kind == "VFR_HUD":
        return Reading(kind, None, height_m=_finite(message.alt),
                       heading_deg=float(message.heading))  # fmt: skip
    if kind == "ALTITUDE":
        boot = message.time_usec / 1e6 if message.time_usec < UNIX_USEC_AFTER else None
        return Reading(kind, boot, height_m=_finite(message.altitude_relative))
    return None


class MavlinkMotion(TrackMotion):
    """A :class:`TrackMotion` filled from a MAVLink link (``udpin:0.0.0.0:14550``,
    ``tcp:HOST:PORT``, a serial device...) in a thread, with the messages and preferences
    of this module's docstring.

    ``clock``: ``boot`` keeps the autopilot's time (frames must be stamped on it:
    replays); ``host`` maps it onto ``time.monotonic()`` through the smallest observed
    (arrival - boot time), which live frames are stamped with (an autopilot reboot, its
    boot time going back by more than a second, starts that mapping afresh).
    ``odometry`` waits up to ``wait_s`` for a position at or after the frame. A link
    that fails, or is silent for ``silence_s``, is reported and reopened with back-off
    (:class:`~mafs_tools.online.link.MavlinkLink`), never fatal."""

    def __init__(
        self, url: str, clock: str = "host", wait_s: float = 0.2, silence_s: float = 2.0
    ) -> None:
        super().__init__(HORIZONTAL_SOURCES, HEIGHT_SOURCES, HEADING_SOURCES)
        if clock not in ("boot", "host"):
            raise InputError(f"--mavlink-clock {clock}: expected boot or host")
        self.link = MavlinkLink(url, "--mavlink")
        self.url, self.clock, self.wait_s, self.silence_s = url, clock, wait_s, silence_s
        self._offset = math.inf
        self._last_boot: tuple[float, float] | None = None
        """(boot time, arrival) of the latest message with a boot time, seconds."""
        self._origin: tuple[float, float] | None = None
        """(lon, lat) of the first GLOBAL_POSITION_INT: its east/north origin."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _stamp(self, boot_s: float | None, arrived: float) -> float | None:
        """The track time of a message (None: it cannot be placed yet)."""
        if boot_s is None:
            if self._last_boot is None:
                return arrived if self.clock == "host" else None
            boot_s = self._last_boot[0] + arrived - self._last_boot[1]
        else:
            rebooted = self._last_boot is not None and boot_s < self._last_boot[0] - 1.0
            if rebooted and self.clock == "host":
                self._offset = math.inf
            self._last_boot = (boot_s, arrived)
        if self.clock == "boot":
            return boot_s
        self._offset = min(self._offset, arrived - boot_s)
        return boot_s + self._offset

    def record(self, reading: Reading, arrived: float) -> None:
        """Add what ``reading`` says to the track (``arrived``: ``time.monotonic()``)."""
        stamp = self._stamp(reading.boot_s, arrived)
        if stamp is None:
            return
        source = reading.source
        if reading.north_m is not None and reading.east_m is not None:
            self.add_horizontal(stamp, reading.east_m, reading.north_m, source)
        if reading.lat is not None and reading.lon is not None:
            if self._origin is None:
                self._origin = (reading.lon, reading.lat)
            east, north = local_offsets_m(lon=reading.lon, lat=reading.lat,
                                          lon0=self._origin[0], lat0=self._origin[1])  # fmt: skip
            self.add_horizontal(stamp, float(east), float(north), source)
        if reading.height_m is not None:
            self.add_height(stamp, reading.height_m, source)
        if reading.heading_deg is not None:
            self.add_heading(stamp, reading.heading_deg, source)

    def _receive(self) -> None:
        quiet_since = time.monotonic()
        while not self._stop.is_set():
            connection = self.link.connection
            if connection is None:  # down: the link reopens itself
                self._stop.wait(0.05)
                quiet_since = time.monotonic()
                continue
            try:
                message = connection.recv_match(type=TELEMETRY_MESSAGES, blocking=True, timeout=0.1)
            except Exception as exc:  # any failure is a loss: a dead receiver would go silent
                self.link.lost(f"{type(exc).__name__}: {exc}")
                continue
            now = time.monotonic()
            if message is None:
                if now - quiet_since > self.silence_s:
                    self.link.lost(f"no telemetry for {now - quiet_since:.1f} s")
                continue
            quiet_since = now
            self.link.ok()
            reading = telemetry_reading(message)
            if reading is not None:
                self.record(reading, now)

    def odometry(self, previous: CapturedFrame | None, frame: CapturedFrame) -> Odometry | None:
        deadline = time.monotonic() + self.wait_s
        while time.monotonic() < deadline:
            last = self.last_time_s
            if last is not None and last >= frame.time_s:
                break
            self._stop.wait(0.005)
        return super().odometry(previous, frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.link.close()
