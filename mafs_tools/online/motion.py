"""Motion sources of ``mafs run``: the odometry between two processed frames.

- :class:`RecordedOdometry`: a route's own per-frame odometry (its ``odom_*`` columns or
  telemetry position deltas, as ``mafs localize`` reads them), composed over the frames
  the loop dropped; with nothing dropped it is exactly the offline odometry.
- :class:`TrackMotion`: a track of local positions, heights and headings sampled in time
  (a video's SRT or flight log, or MAVLink), interpolated at the two frames' times.
- :class:`MavlinkMotion`: that track filled live from MAVLink ``LOCAL_POSITION_NED``
  (position in the autopilot's local frame: its own dead reckoning, never GNSS here)
  and ``ATTITUDE`` (heading), received in a thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence

import numpy as np

from localization.motion import Odometry
from localization.online import CapturedFrame
from mafs_tools.errors import InputError
from mafs_tools.geo import angle_difference_deg, body_to_east_north, east_north_to_body

_log = logging.getLogger(__name__)


def compose_odometry(steps: Sequence[Odometry]) -> Odometry:
    """One odometry equal to applying ``steps`` in turn (each in the body frame the last
    left; world-frame steps add up as they are). A single step is returned as it is."""
    if len(steps) == 1:
        return steps[0]
    if all(s.east_m is not None and s.north_m is not None for s in steps):
        east = math.fsum(s.east_m or 0.0 for s in steps)
        north = math.fsum(s.north_m or 0.0 for s in steps)
        return Odometry(
            forward_m=math.hypot(east, north),
            dyaw_deg=math.fsum(s.dyaw_deg for s in steps),
            dalt_m=math.fsum(s.dalt_m for s in steps),
            east_m=east,
            north_m=north,
        )
    east = north = yaw = 0.0  # in the body frame of the first frame (heading 0 = forward)
    for step in steps:
        de, dn = body_to_east_north(step.forward_m, step.right_m, yaw)
        east, north, yaw = east + float(de), north + float(dn), yaw + step.dyaw_deg
    return Odometry(
        forward_m=north, right_m=east, dyaw_deg=yaw, dalt_m=math.fsum(s.dalt_m for s in steps)
    )


class RecordedOdometry:
    """The odometry of a recorded route, frame by frame (``sequence`` = its row)."""

    def __init__(
        self, odometry: Sequence[Odometry | None], headings: Sequence[float] | None = None
    ) -> None:
        self._odometry = list(odometry)
        self._headings = None if headings is None else [float(h) for h in headings]
        """The route's compass headings per row (``compass_yaw_deg``), degrees; NaN: none."""

    def heading_deg(self, frame: CapturedFrame) -> float | None:
        if self._headings is None or not math.isfinite(self._headings[frame.sequence]):
            return None
        return self._headings[frame.sequence]

    def odometry(self, previous: CapturedFrame | None, frame: CapturedFrame) -> Odometry | None:
        if previous is None:
            return None
        steps = [s for s in self._odometry[previous.sequence + 1 : frame.sequence + 1] if s]
        return compose_odometry(steps) if steps else Odometry()


class TrackMotion:
    """A local track: times (s), east/north (m, from any fixed origin), height (m) and
    heading (deg, NaN where unknown), appended in time order and interpolated."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._time: list[float] = []
        self._east: list[float] = []
        self._north: list[float] = []
        self._alt: list[float] = []
        self._yaw_time: list[float] = []
        self._yaw: list[float] = []

    def add_position(self, time_s: float, east_m: float, north_m: float, alt_m: float) -> None:
        with self._lock:
            if self._time and time_s <= self._time[-1]:
                return  # out of order or repeated: the track keeps time order
            self._time.append(time_s)
            self._east.append(east_m)
            self._north.append(north_m)
            self._alt.append(alt_m)

    def add_heading(self, time_s: float, yaw_deg: float) -> None:
        with self._lock:
            if self._yaw_time and time_s <= self._yaw_time[-1]:
                return
            self._yaw_time.append(time_s)
            self._yaw.append(yaw_deg % 360.0)

    @property
    def last_time_s(self) -> float | None:
        with self._lock:
            return self._time[-1] if self._time else None

    def _heading(self, time_s: float) -> float:
        if not self._yaw:
            return math.nan
        times, yaws = np.asarray(self._yaw_time), np.unwrap(np.radians(self._yaw))
        return float(np.degrees(np.interp(time_s, times, yaws)) % 360.0)

    def _position(self, time_s: float) -> tuple[float, float, float]:
        times = np.asarray(self._time)
        return tuple(  # type: ignore[return-value]
            float(np.interp(time_s, times, np.asarray(values)))
            for values in (self._east, self._north, self._alt)
        )

    def heading_deg(self, frame: CapturedFrame) -> float | None:
        """The track's heading interpolated at the frame's time (None before any)."""
        with self._lock:
            heading = self._heading(frame.time_s)
        return heading if math.isfinite(heading) else None

    def odometry(self, previous: CapturedFrame | None, frame: CapturedFrame) -> Odometry | None:
        if previous is None:
            return None
        with self._lock:
            if not self._time:
                return Odometry()
            e0, n0, a0 = self._position(previous.time_s)
            e1, n1, a1 = self._position(frame.time_s)
            yaw0, yaw1 = self._heading(previous.time_s), self._heading(frame.time_s)
        east, north = e1 - e0, n1 - n0
        known = math.isfinite(yaw0) and math.isfinite(yaw1)
        forward, right = east_north_to_body(east, north, yaw0 if known else 0.0)
        return Odometry(
            forward_m=float(forward),
            right_m=float(right),
            dyaw_deg=float(angle_difference_deg(yaw1, yaw0)) if known else 0.0,
            dalt_m=a1 - a0,
            east_m=east,
            north_m=north,
        )


class MavlinkMotion(TrackMotion):
    """A :class:`TrackMotion` filled from a MAVLink link (``udpin:0.0.0.0:14550``, a
    serial device...): ``LOCAL_POSITION_NED`` (x north, y east, z down, metres) and
    ``ATTITUDE`` (yaw, rad), at the autopilot's ``time_boot_ms``.

    ``clock``: ``boot`` keeps the autopilot's time (frames must be stamped on it:
    replays); ``host`` maps it onto ``time.monotonic()`` through the smallest observed
    (arrival - boot time), which live frames are stamped with. ``odometry`` waits up to
    ``wait_s`` for a position at or after the frame; a link silent for ``silence_s`` is
    reported (once per silence)."""

    def __init__(
        self, url: str, clock: str = "host", wait_s: float = 0.2, silence_s: float = 2.0
    ) -> None:
        super().__init__()
        from pymavlink import mavutil

        if clock not in ("boot", "host"):
            raise InputError(f"--mavlink-clock {clock}: expected boot or host")
        try:
            self._link = mavutil.mavlink_connection(url)
        except (OSError, ValueError) as exc:
            raise InputError(f"--mavlink {url}: cannot open ({exc})") from None
        self.url, self.clock, self.wait_s, self.silence_s = url, clock, wait_s, silence_s
        self._offset = math.inf
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _stamp(self, boot_ms: int, arrived: float) -> float:
        boot_s = boot_ms / 1000.0
        if self.clock == "boot":
            return boot_s
        self._offset = min(self._offset, arrived - boot_s)
        return boot_s + self._offset

    def _receive(self) -> None:
        quiet_since, reported = time.monotonic(), False
        while not self._stop.is_set():
            try:
                message = self._link.recv_match(
                    type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=0.1
                )
            except OSError as exc:
                _log.warning("%s: %s; retrying", self.url, exc)
                self._stop.wait(1.0)
                continue
            now = time.monotonic()
            if message is None:
                if not reported and now - quiet_since > self.silence_s:
                    _log.warning("%s: no telemetry for %.0f s", self.url, now - quiet_since)
                    reported = True
                continue
            quiet_since, reported = now, False
            stamp = self._stamp(message.time_boot_ms, now)
            if message.get_type() == "LOCAL_POSITION_NED":
                self.add_position(stamp, float(message.y), float(message.x), -float(message.z))
            else:
                self.add_heading(stamp, math.degrees(float(message.yaw)))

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
        self._link.close()
