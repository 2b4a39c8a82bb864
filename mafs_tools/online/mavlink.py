"""MAVLink telemetry in: the autopilot's messages as the odometry, height and heading of
``mafs run`` (:class:`MavlinkMotion`).

Messages read, and which one wins when several arrive (first listed first; a step uses
the first source whose samples span both of its frames, so it never mixes two origins):

- horizontal step: ``LOCAL_POSITION_NED`` (x north, y east, metres: the autopilot's local
  frame), then ``GLOBAL_POSITION_INT`` (lat/lon deltas about its first fix, as the offline
  odometry reads a telemetry's positions), then ``OPTICAL_FLOW_RAD`` (a flow sensor's
  rate-compensated flow times its rangefinder's distance, or the height when it has none,
  turned north/east by the heading and added up: :func:`flow_body_step_m`); or only the
  one of them ``horizontal`` names;
- height (its change between frames is the step's ``dalt_m``, as a telemetry's
  ``alt_m``): ``ALTITUDE.altitude_relative``, ``GLOBAL_POSITION_INT.relative_alt`` (the
  barometric height above home), ``LOCAL_POSITION_NED`` (-z), ``VFR_HUD.alt``;
- heading (the step's turn and each frame's compass yaw prior, ``localize.yaw_prior_deg``):
  ``ATTITUDE.yaw``, ``GLOBAL_POSITION_INT.hdg``, ``VFR_HUD.heading``.

The autopilot's ``HEARTBEAT`` (one whose ``autopilot`` is not ``MAV_AUTOPILOT_INVALID``:
not a GCS's, nor mafs's own) is watched: one not heard for more than 3 s is reported
(:class:`~mafs_tools.online.link.HeartbeatWatch`).

Messages stamped with ``time_boot_ms`` (or ``ALTITUDE``'s and ``OPTICAL_FLOW_RAD``'s
boot-time ``time_usec``) are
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
from mafs_tools.geo import body_to_east_north, local_offsets_m
from mafs_tools.online.link import HEARTBEAT_TIMEOUT_S, HeartbeatWatch, MavlinkLink
from mafs_tools.online.motion import TrackMotion

FLOW = "OPTICAL_FLOW_RAD"
HORIZONTAL_SOURCES = ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", FLOW)
HEIGHT_SOURCES = ("ALTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD")
HEADING_SOURCES = ("ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD")
TELEMETRY_MESSAGES = sorted({*HORIZONTAL_SOURCES, *HEIGHT_SOURCES, *HEADING_SOURCES})
RECEIVED = [*TELEMETRY_MESSAGES, "HEARTBEAT"]
MAV_AUTOPILOT_INVALID = 8
"""``HEARTBEAT.autopilot`` of a component that is no autopilot (a GCS, a companion)."""
UNKNOWN_HDG = 65535
"""``GLOBAL_POSITION_INT.hdg`` when the autopilot does not know its heading."""
UNIX_USEC_AFTER = 10**15
"""A ``time_usec`` above this (about 31 years) is Unix time, not time since boot."""


@dataclass(frozen=True)
class Flow:
    """What one ``OPTICAL_FLOW_RAD`` measured over its ``interval_s`` (seconds): the flow
    about the sensor's x and y axes less the sensor's own rotation there (``x_rad``,
    ``y_rad``: ``integrated_x - integrated_xgyro``, ``integrated_y - integrated_ygyro``),
    the rangefinder's ``distance_m`` (None: unknown), ``quality`` (0: no valid flow, up to
    255) and the ``sensor_id``."""

    x_rad: float
    y_rad: float
    interval_s: float
    distance_m: float | None
    quality: int
    sensor_id: int = 0


def flow_body_step_m(flow: Flow, distance_m: float) -> tuple[float, float]:
    """The ground displacement (forward, right) in metres that ``flow`` saw at
    ``distance_m`` from the ground, the sensor looking down with its x axis forward and y
    right (the body's axes). MAVLink's signs: motion along +x gives a positive flow about
    y, motion along +y a negative flow about x (a sensor's right-hand rotation gives a
    positive flow, which the gyro terms take out)."""
    return flow.y_rad * distance_m, -flow.x_rad * distance_m


@dataclass
class FlowCounts:
    """The ``OPTICAL_FLOW_RAD`` messages a track took (``used``) and skipped: ``quality_0``
    (no valid flow) and ``unusable`` (no distance and no height yet, no heading yet, no
    integration time, a value that is not finite, or a second sensor)."""

    used: int = 0
    quality_0: int = 0
    unusable: int = 0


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
    flow: Flow | None = None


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
        return Reading(
            kind, _boot_s(message.time_usec), height_m=_finite(message.altitude_relative)
        )
    if kind == FLOW:
        distance = _finite(message.distance)
        flow = Flow(
            x_rad=message.integrated_x - message.integrated_xgyro,
            y_rad=message.integrated_y - message.integrated_ygyro,
            interval_s=message.integration_time_us / 1e6,
            distance_m=distance if distance is not None and distance >= 0 else None,
            quality=message.quality,
            sensor_id=message.sensor_id,
        )
        return Reading(kind, _boot_s(message.time_usec), flow=flow)
    return None


def _boot_s(time_usec: int) -> float | None:
    """A ``time_usec`` since boot in seconds (None: it is Unix time)."""
    return time_usec / 1e6 if time_usec < UNIX_USEC_AFTER else None


class MavlinkMotion(TrackMotion):
    """A :class:`TrackMotion` filled from a MAVLink link (``udpin:0.0.0.0:14550``,
    ``tcp:HOST:PORT``, a serial device...) in a thread, with the messages and preferences
    of this module's docstring; ``horizontal``: ``auto`` (that preference) or the one
    message of :data:`HORIZONTAL_SOURCES` the horizontal step comes from.

    ``clock``: ``boot`` keeps the autopilot's time (frames must be stamped on it:
    replays); ``host`` maps it onto ``time.monotonic()`` through the smallest observed
    (arrival - boot time), which live frames are stamped with (an autopilot reboot, its
    boot time going back by more than a second, starts that mapping afresh).
    ``odometry`` waits up to ``wait_s`` for a position at or after the frame. A link
    that fails, or is silent for ``silence_s``, is reported and reopened with back-off
    (:class:`~mafs_tools.online.link.MavlinkLink`), never fatal; an autopilot whose
    HEARTBEAT is not heard for ``heartbeat_timeout_s`` is reported (``heartbeat``)."""

    def __init__(
        self,
        url: str,
        clock: str = "host",
        wait_s: float = 0.2,
        silence_s: float = 2.0,
        horizontal: str = "auto",
        heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
    ) -> None:
        if horizontal != "auto" and horizontal not in HORIZONTAL_SOURCES:
            raise InputError(
                f"--mavlink-horizontal {horizontal}: expected auto or one of {HORIZONTAL_SOURCES}"
            )
        sources = HORIZONTAL_SOURCES if horizontal == "auto" else (horizontal,)
        super().__init__(sources, HEIGHT_SOURCES, HEADING_SOURCES, stepped=(FLOW,))
        if clock not in ("boot", "host"):
            raise InputError(f"--mavlink-clock {clock}: expected boot or host")
        self.flow = FlowCounts()
        self._flow_sensor: int | None = None
        """The ``sensor_id`` of the first ``OPTICAL_FLOW_RAD``: the one flow sensor read."""
        self.link = MavlinkLink(url, "--mavlink")
        self.url, self.clock, self.wait_s, self.silence_s = url, clock, wait_s, silence_s
        self.heartbeat = HeartbeatWatch(f"--mavlink {url}", time.monotonic(), heartbeat_timeout_s)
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
        if reading.flow is not None:
            self._record_flow(stamp, reading.flow)

    def _record_flow(self, stamp: float, flow: Flow) -> None:
        """Add the displacement ``flow`` saw over the interval ending at ``stamp`` (track
        time, seconds) to the flow's positions, at the rangefinder's distance or else the
        height, turned by the heading at the interval's middle; or count it skipped."""
        if FLOW not in self._horizontal:  # another message was chosen for the step
            return
        if flow.quality == 0:
            self.flow.quality_0 += 1
            return
        if self._flow_sensor is None:
            self._flow_sensor = flow.sensor_id
        middle = stamp - flow.interval_s / 2
        distance = flow.distance_m if flow.distance_m is not None else self.height_at(middle)
        yaw = self.heading_at(middle)
        finite = math.isfinite(flow.x_rad) and math.isfinite(flow.y_rad)
        usable = finite and flow.interval_s > 0 and flow.sensor_id == self._flow_sensor
        if distance is None or yaw is None or not usable:
            self.flow.unusable += 1
            return
        forward, right = flow_body_step_m(flow, distance)
        east, north = body_to_east_north(forward, right, yaw)
        if self.add_horizontal_step(stamp - flow.interval_s, stamp, east, north, FLOW):
            self.flow.used += 1

    def _receive(self) -> None:
        quiet_since = time.monotonic()
        while not self._stop.is_set():
            self.heartbeat.check(time.monotonic())
            connection = self.link.connection
            if connection is None:  # down: the link reopens itself
                self._stop.wait(0.05)
                quiet_since = time.monotonic()
                continue
            try:
                message = connection.recv_match(type=RECEIVED, blocking=True, timeout=0.1)
            except Exception as exc:  # any failure is a loss: a dead receiver would go silent
                self.link.lost(f"{type(exc).__name__}: {exc}")
                continue
            now = time.monotonic()
            if message is not None and message.get_type() == "HEARTBEAT":
                if message.autopilot != MAV_AUTOPILOT_INVALID:
                    self.heartbeat.beat(now)
                continue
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
