"""Where ``mafs run`` sends its fixes: MAVLink ``GPS_INPUT`` or ``VISION_POSITION_ESTIMATE``
to an autopilot, NMEA 0183 ``GGA`` + ``RMC`` to any GPS-input device, JSON lines to a file
or stdout.

Each sink turns a :class:`localization.online.Fix` into its wire format (pure functions,
tested alone) and writes it to a transport opened from a connection string:
``udpout:HOST:PORT`` / ``udpin:...`` / ``tcp:HOST:PORT`` / a serial device (pymavlink's
strings; a lost link is reopened with back-off, :mod:`mafs_tools.online.link`) for MAVLink,
``udp:HOST:PORT`` or ``serial:DEVICE[:BAUD]`` for NMEA, a path or ``-`` for JSON lines.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

import numpy as np

from localization.estimate import ModeCovariance
from localization.online import Fix
from mafs_tools.errors import InputError
from mafs_tools.geo import local_offsets_m
from mafs_tools.online.link import MavlinkLink

GPS_EPOCH_UNIX_S = 315_964_800
"""1980-01-06T00:00:00Z, the start of GPS time, in Unix seconds."""
GPS_LEAP_SECONDS = 18
"""GPS time - UTC since 2017-01-01 (no leap second has been added since)."""
SECONDS_PER_WEEK = 604_800

# MAVLink GPS_INPUT_IGNORE_FLAGS
IGNORE_ALT = 1
IGNORE_HDOP = 2
IGNORE_VDOP = 4
IGNORE_VEL_HORIZ = 8
IGNORE_VEL_VERT = 16
IGNORE_SPEED_ACCURACY = 32
IGNORE_HORIZONTAL_ACCURACY = 64
IGNORE_VERTICAL_ACCURACY = 128

FIX_NONE = 0
FIX_3D = 3
NMEA_FIX_INVALID = 0
NMEA_FIX_ESTIMATED = 6
"""GGA fix quality 6: estimated (dead reckoning), the closest NMEA has to a map match."""


def gps_week_time(unix_s: float) -> tuple[int, int]:
    """(GPS week, milliseconds into the week) of a Unix time in seconds."""
    gps_s = unix_s - GPS_EPOCH_UNIX_S + GPS_LEAP_SECONDS
    week = int(gps_s // SECONDS_PER_WEEK)
    return week, round((gps_s - week * SECONDS_PER_WEEK) * 1000)


@dataclass(frozen=True)
class GpsInput:
    """The fields of one MAVLink ``GPS_INPUT`` message (units as MAVLink defines them)."""

    time_usec: int
    gps_id: int
    ignore_flags: int
    time_week_ms: int
    time_week: int
    fix_type: int
    lat: int
    """degE7"""
    lon: int
    """degE7"""
    alt: float
    """m above mean sea level"""
    horiz_accuracy: float
    """m"""
    satellites_visible: int
    yaw: int
    """cdeg, 1..36000 (36000: north); 0: not available"""

    def send_args(self) -> tuple[Any, ...]:
        """The positional arguments of pymavlink's ``gps_input_send``."""
        return (
            self.time_usec, self.gps_id, self.ignore_flags, self.time_week_ms, self.time_week,
            self.fix_type, self.lat, self.lon, self.alt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            self.horiz_accuracy, 0.0, self.satellites_visible, self.yaw,
        )  # fmt: skip


def gps_input(fix: Fix, unix_s: float, ground_amsl_m: float | None, gps_id: int = 0) -> GpsInput:
    """The ``GPS_INPUT`` of ``fix`` sent at ``unix_s``: fix type 3 for a valid fix, 0
    otherwise; no velocity, DOP or vertical accuracy (ignored); the altitude only when
    the mapped ground's height above sea level ``ground_amsl_m`` is known."""
    week, week_ms = gps_week_time(unix_s)
    ignore = (
        IGNORE_HDOP | IGNORE_VDOP | IGNORE_VEL_HORIZ | IGNORE_VEL_VERT | IGNORE_SPEED_ACCURACY
    ) | IGNORE_VERTICAL_ACCURACY
    if ground_amsl_m is None:
        ignore |= IGNORE_ALT
    yaw_cdeg = round(fix.yaw_deg % 360.0 * 100) or 36000
    return GpsInput(
        time_usec=int(unix_s * 1e6),
        gps_id=gps_id,
        ignore_flags=ignore,
        time_week_ms=week_ms,
        time_week=week,
        fix_type=FIX_3D if fix.valid else FIX_NONE,
        lat=round(fix.lat * 1e7),
        lon=round(fix.lon * 1e7),
        alt=float(fix.alt_m + ground_amsl_m) if ground_amsl_m is not None else 0.0,
        horiz_accuracy=float(fix.accuracy_m),
        satellites_visible=0,
        yaw=yaw_cdeg if fix.valid else 0,
    )


MAVLINK_MESSAGES = ("gps_input", "vision_position_estimate")
"""What ``--mavlink-out-msg`` may name."""
HEARTBEAT_PERIOD_S = 1.0
"""How often the MAVLink sink sends its own HEARTBEAT, seconds."""
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
HEARTBEAT_ARGS = (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
"""``heartbeat_send``'s type, autopilot, base mode, custom mode and system status: a
companion computer (no autopilot, no modes), active."""
RADIUS_90_PER_SIGMA = math.sqrt(-2.0 * math.log(0.1))
"""The radius that holds 90 % of a round 2-D Gaussian's mass, in its per-axis sigmas."""
UNMEASURED_ANGLE_VARIANCE_RAD2 = math.pi**2
"""The variance of an angle the filter does not estimate (roll, pitch), rad^2."""


@dataclass(frozen=True)
class LocalOrigin:
    """The origin of ``VISION_POSITION_ESTIMATE``'s local NED frame: WGS 84 degrees and
    metres above the mapped ground (the frame's x points north, y east, z down)."""

    lat: float
    lon: float
    alt_m: float = 0.0


@dataclass(frozen=True)
class VisionPositionEstimate:
    """The fields of one MAVLink ``VISION_POSITION_ESTIMATE`` (metres, radians)."""

    usec: int
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    covariance: tuple[float, ...]
    """The upper-right triangle of the 6 x 6 covariance of (x, y, z, roll, pitch, yaw),
    row by row (21 values)."""
    reset_counter: int

    def send_args(self) -> tuple[Any, ...]:
        """The positional arguments of pymavlink's ``vision_position_estimate_send``."""
        return (self.usec, self.x, self.y, self.z, self.roll, self.pitch, self.yaw,
                list(self.covariance), self.reset_counter)  # fmt: skip


def pose_covariance(accuracy_m: float, spread: ModeCovariance | None) -> tuple[float, ...]:
    """The 21 upper-triangle values, row by row, of a fix's pose covariance (x north,
    y east, z down, roll, pitch, yaw; m^2, rad^2); ``spread``: how the particles of the
    fix's mode spread (None: unknown, as before a fix: NaN first, MAVLink's "unknown").

    The x/y block is the particles' covariance (its shape: both variances and their
    cross term) scaled to the size the fix's calibrated horizontal ``accuracy_m`` claims:
    its trace is that of a round Gaussian whose 90 % radius is ``accuracy_m`` (the
    particle spread alone covers too little of the true error, see
    :data:`localization.online.ACCURACY_SPREAD_FACTOR`); a cloud with no horizontal
    spread gives that round Gaussian. z and yaw: the particles' own altitude and yaw variances (not
    calibrated); roll and pitch: unmeasured (the filter estimates neither)."""
    if spread is None:
        return (math.nan,) + (0.0,) * 20
    round_m2 = (accuracy_m / RADIUS_90_PER_SIGMA) ** 2
    trace = spread.north_m2 + spread.east_m2
    if trace > 0:
        scale = 2 * round_m2 / trace
        north, north_east, east = (v * scale for v in
                                   (spread.north_m2, spread.north_east_m2, spread.east_m2))  # fmt: skip
    else:
        north, north_east, east = round_m2, 0.0, round_m2
    yaw_rad2 = spread.yaw_deg2 * math.radians(1.0) ** 2
    matrix = np.diag([north, east, spread.alt_m2, UNMEASURED_ANGLE_VARIANCE_RAD2,
                      UNMEASURED_ANGLE_VARIANCE_RAD2, yaw_rad2])  # fmt: skip
    matrix[0, 1] = north_east
    return tuple(float(v) for v in matrix[np.triu_indices(6)])


def vision_position_estimate(
    fix: Fix, origin: LocalOrigin, usec: int, reset_counter: int
) -> VisionPositionEstimate:
    """The ``VISION_POSITION_ESTIMATE`` of a valid ``fix`` in the NED frame about
    ``origin``, at ``usec`` (microseconds); ``reset_counter`` modulo 256."""
    east, north = local_offsets_m(lon=fix.lon, lat=fix.lat, lon0=origin.lon, lat0=origin.lat)
    yaw = math.radians((fix.yaw_deg + 180.0) % 360.0 - 180.0)
    return VisionPositionEstimate(
        usec=usec, x=float(north), y=float(east), z=-(fix.alt_m - origin.alt_m), roll=0.0,
        pitch=0.0, yaw=yaw, covariance=pose_covariance(fix.accuracy_m, fix.covariance),
        reset_counter=reset_counter % 256,
    )  # fmt: skip


class VisionState:
    """What ``VISION_POSITION_ESTIMATE`` needs across fixes: the frame's origin (given, or
    the first valid fix) and the reset counter, incremented each time a valid fix follows
    a spell without one after an earlier valid fix (the filter may come back on another
    mode: the estimate can jump)."""

    def __init__(self, origin: LocalOrigin | None) -> None:
        self.origin = origin
        self.reset_counter = 0
        self._lost = False
        self._seen_valid = False

    def update(self, fix: Fix) -> LocalOrigin | None:
        """Take ``fix`` into account; the origin to send it about (None: not sent, it is
        not valid)."""
        if not fix.valid:
            self._lost = self._seen_valid
            return None
        if self.origin is None:
            self.origin = LocalOrigin(fix.lat, fix.lon, fix.alt_m)
        if self._lost:
            self.reset_counter += 1
            self._lost = False
        self._seen_valid = True
        return self.origin


class MavlinkSink:
    """Sends each fix on a MAVLink link (``udpout:HOST:PORT``, ``tcp:HOST:PORT``, a serial
    device...) with the given system and component ids, as ``GPS_INPUT`` (every fix; fix
    type 0 when not valid) or ``VISION_POSITION_ESTIMATE`` (valid fixes only, in a local
    NED frame about ``origin`` or the first valid fix), and a ``HEARTBEAT`` of its own
    (:data:`HEARTBEAT_ARGS`) every :data:`HEARTBEAT_PERIOD_S` from a thread, so that the
    autopilot and a GCS see the companion whether fixes come or not. A link that fails is
    reported and reopened with back-off; fixes sent while it is down are counted in
    ``unsent``, heartbeats sent in ``heartbeats``."""

    def __init__(
        self,
        url: str,
        system_id: int = 1,
        component_id: int = 220,
        ground_amsl_m: float | None = None,
        baud: int = 57600,
        message: str = "gps_input",
        origin: LocalOrigin | None = None,
    ) -> None:
        if message not in MAVLINK_MESSAGES:
            raise InputError(f"--mavlink-out-msg {message}: expected one of {MAVLINK_MESSAGES}")
        self.link = MavlinkLink(url, "--mavlink-out", source_system=system_id,
                                source_component=component_id, baud=baud)  # fmt: skip
        self._ground, self.message = ground_amsl_m, message
        self.vision = VisionState(origin)
        self.unsent = 0
        self.heartbeats = 0
        self._writing = threading.Lock()
        """One message at a time on the link (fixes and heartbeats come from two threads)."""
        self._closed = threading.Event()
        self._beating = threading.Thread(target=self._beat, daemon=True)
        self._beating.start()

    def _beat(self) -> None:
        while True:
            self.heartbeats += self._write("heartbeat", HEARTBEAT_ARGS)
            if self._closed.wait(HEARTBEAT_PERIOD_S):
                return

    def _write(self, name: str, args: tuple[Any, ...]) -> bool:
        """Send one ``name`` message; whether it went (a failure loses the link)."""
        connection = self.link.connection
        if connection is None:
            return False
        try:
            with self._writing:
                getattr(connection.mav, f"{name}_send")(*args)
        except OSError as exc:
            self.link.lost(str(exc))
            return False
        self.link.ok()
        return True

    def send(self, fix: Fix) -> None:
        now = time.time()
        if self.message == "vision_position_estimate":
            origin = self.vision.update(fix)
            if origin is None:
                return
            usec = int((now - fix.latency_s) * 1e6)  # the frame's arrival, Unix time
            counter = self.vision.reset_counter
            args = vision_position_estimate(fix, origin, usec, counter).send_args()
        else:
            args = gps_input(fix, now, self._ground).send_args()
        if not self._write(self.message, args):
            self.unsent += 1

    def close(self) -> None:
        self._closed.set()
        self._beating.join(timeout=2)
        self.link.close()


def nmea_checksum(body: str) -> str:
    """The two hex digits of the XOR of the sentence's characters between ``$`` and ``*``."""
    value = 0
    for char in body:
        value ^= ord(char)
    return f"{value:02X}"


def _sentence(body: str) -> str:
    return f"${body}*{nmea_checksum(body)}\r\n"


def _nmea_angle(value: float, degree_digits: int, hemispheres: str) -> tuple[str, str]:
    """(``ddmm.mmmmmm`` or ``dddmm.mmmmmm``, hemisphere letter) of signed degrees."""
    hemisphere = hemispheres[0] if value >= 0 else hemispheres[1]
    magnitude = abs(value)
    degrees = int(magnitude)
    minutes = (magnitude - degrees) * 60
    if round(minutes, 6) >= 60:  # 59.9999999 rounds up
        degrees, minutes = degrees + 1, 0.0
    return f"{degrees:0{degree_digits}d}{minutes:09.6f}", hemisphere


def nmea_sentences(fix: Fix, unix_s: float, ground_amsl_m: float | None) -> tuple[str, str]:
    """``GGA`` and ``RMC`` sentences of ``fix`` at ``unix_s`` (GGA quality 6 when valid,
    0 when not; RMC status A or V, mode E or N)."""
    utc = datetime.fromtimestamp(unix_s, tz=timezone.utc)
    hms = utc.strftime("%H%M%S") + f".{utc.microsecond // 10_000:02d}"
    lat, ns = _nmea_angle(fix.lat, 2, "NS")
    lon, ew = _nmea_angle(fix.lon, 3, "EW")
    quality = NMEA_FIX_ESTIMATED if fix.valid else NMEA_FIX_INVALID
    alt = f"{fix.alt_m + ground_amsl_m:.1f}" if ground_amsl_m is not None else ""
    hdop = f"{min(fix.accuracy_m / 5.0, 99.9):.1f}" if fix.valid else "99.9"
    gga = f"GPGGA,{hms},{lat},{ns},{lon},{ew},{quality},00,{hdop},{alt},M,,M,,"
    status, mode = ("A", "E") if fix.valid else ("V", "N")
    course = f"{fix.yaw_deg % 360.0:.1f}"
    rmc = f"GPRMC,{hms},{status},{lat},{ns},{lon},{ew},,{course},{utc:%d%m%y},,,{mode}"
    return _sentence(gga), _sentence(rmc)


def _open_nmea(url: str) -> Any:
    """A writer of bytes for ``udp:HOST:PORT`` or ``serial:DEVICE[:BAUD]``."""
    kind, _, rest = url.partition(":")
    if kind == "udp":
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError(f"--nmea-out {url}: expected udp:HOST:PORT")
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = (host, int(port))
        return lambda data: udp.sendto(data, target), udp.close
    if kind == "serial":
        import serial

        device, _, baud = rest.partition(":")
        try:
            port_ = serial.Serial(device, int(baud) if baud else 9600, timeout=0, write_timeout=0)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise InputError(f"--nmea-out {url}: cannot open ({exc})") from None
        return port_.write, port_.close
    raise InputError(f"--nmea-out {url}: expected udp:HOST:PORT or serial:DEVICE[:BAUD]")


class NmeaSink:
    """Sends ``GGA`` + ``RMC`` of each fix over UDP or a serial port."""

    def __init__(self, url: str, ground_amsl_m: float | None = None) -> None:
        self._write, self._close = _open_nmea(url)
        self._ground = ground_amsl_m

    def send(self, fix: Fix) -> None:
        for sentence in nmea_sentences(fix, time.time(), self._ground):
            with contextlib.suppress(OSError):  # a port or peer down now: the next fix tries
                self._write(sentence.encode("ascii"))

    def close(self) -> None:
        self._close()


class JsonLinesSink:
    """One JSON object per fix (:meth:`Fix.to_json`), flushed line by line, to a file
    (appended) or ``-`` (stdout)."""

    def __init__(self, target: str) -> None:
        self._own = target != "-"
        if self._own:
            path = Path(target)
            if path.is_dir():
                raise InputError(f"--jsonl {target}: is a folder; give a file or -")
            self._handle: IO[str] = open(path, "a", encoding="utf-8")  # noqa: SIM115
        else:
            self._handle = sys.stdout

    def send(self, fix: Fix) -> None:
        record = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                  for k, v in fix.to_json().items()}  # fmt: skip
        self._handle.write(json.dumps(record, allow_nan=False) + "\n")
        self._handle.flush()

    def close(self) -> None:
        if self._own:
            self._handle.close()
