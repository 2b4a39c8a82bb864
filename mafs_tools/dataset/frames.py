"""The per-frame table of a route: ``route/telemetry.csv`` and the legacy ``route/gps.txt``."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.dataset.plausible import (
    MAX_ALTITUDE_M,
    MAX_CLIMB_MPS,
    MAX_SPEED_MPS,
    altitude_problem,
    ground_distances_m,
    jump_message,
    too_fast,
)
from mafs_tools.errors import DatasetError, MissingFileError
from mafs_tools.geo import Pose

YAW_UNKNOWN = "unknown"
"""``yaw_source`` of a frame whose heading nobody recorded (``yaw_deg`` left empty)."""


def is_bare_name(name: str) -> bool:
    """A file name that stays inside its folder: no separators, not ``.``/``..``, no NUL."""
    return (
        bool(name)
        and name not in (".", "..")
        and not any(c in name for c in ("/", "\\", "\0"))
        and not (len(name) > 1 and name[1] == ":")
    )


REQUIRED_COLUMNS = ("frame", "time_s", "lat", "lon", "alt_m", "yaw_deg")
ODOMETRY_COLUMNS = ("odom_forward_m", "odom_right_m", "odom_dyaw_deg", "odom_dalt_m")
"""Optional odometry into each frame from the previous one (docs/dataset-format.md)."""
COMPASS_COLUMN = "compass_yaw_deg"
"""Optional column: the heading the drone reports (its compass / attitude estimate, not a
course derived from the GNSS track), degrees; the yaw prior of ``mafs localize``."""
SENSOR_YAW_SOURCES = frozenset({"gimbal", "drone", "exif_direction"})
"""``yaw_source`` values that are the aircraft's own heading reading (an SRT's ``gb_yaw``
or ``drone_yaw``, a flight log's yaw, a photo's XMP yaw or EXIF image direction), so a
``compass_yaw_deg``; ``track``, ``gps_track`` (courses over the ground) are not."""
KIDNAPPED_COLUMN = "kidnapped"
"""Optional column: 1 on a row whose position was moved on purpose since the previous row
(a simulated kidnapping, ``mafs simulate --kidnap-frame``); the speed limit does not apply
to that one step."""
TEXT_COLUMNS = frozenset({"frame", "yaw_source"})
"""Columns kept as text; every other optional column is parsed as a float."""


@dataclass(frozen=True)
class RowIssue:
    """A problem in one line of a table file (``line`` counts from 1, the header included)."""

    line: int
    message: str


@dataclass(frozen=True, eq=False)
class FrameTable:
    """One row per frame: file name, time and the pose of the camera.

    Arrays are ``(N,)`` float64: ``time_s`` seconds since the video start, ``lat``/``lon``
    WGS84 degrees, ``alt_m`` metres above ground, ``yaw_deg`` degrees clockwise from north.
    ``extra`` holds optional columns by name (float arrays, or object arrays of text).
    """

    frame: tuple[str, ...]
    time_s: NDArray[np.float64]
    lat: NDArray[np.float64]
    lon: NDArray[np.float64]
    alt_m: NDArray[np.float64]
    yaw_deg: NDArray[np.float64]
    extra: Mapping[str, NDArray[np.generic]] = field(default_factory=dict)

    @classmethod
    def build(
        cls,
        *,
        frame: Sequence[str],
        time_s: ArrayLike,
        lat: ArrayLike,
        lon: ArrayLike,
        alt_m: ArrayLike,
        yaw_deg: ArrayLike,
        extra: Mapping[str, ArrayLike] | None = None,
    ) -> FrameTable:
        """Build a table from sequences, checking that every column has one value per frame."""
        n = len(frame)
        columns = {
            name: np.asarray(values, dtype=np.float64).reshape(-1)
            for name, values in (
                ("time_s", time_s),
                ("lat", lat),
                ("lon", lon),
                ("alt_m", alt_m),
                ("yaw_deg", yaw_deg),
            )
        }
        extras: dict[str, NDArray[np.generic]] = {}
        for name, values in (extra or {}).items():
            dtype = object if name in TEXT_COLUMNS else np.float64
            extras[name] = np.asarray(values, dtype=dtype).reshape(-1)
        for name, array in [*columns.items(), *extras.items()]:
            if len(array) != n:
                raise DatasetError(f"column {name} has {len(array)} values for {n} frames")
        return cls(tuple(str(f) for f in frame), extra=extras, **columns)

    def __len__(self) -> int:
        return len(self.frame)

    def pose(self, index: int) -> Pose:
        """The pose of frame ``index``."""
        return Pose(
            lat=float(self.lat[index]),
            lon=float(self.lon[index]),
            alt_m=float(self.alt_m[index]),
            yaw_deg=float(self.yaw_deg[index]),
        )

    def take(self, indices: ArrayLike) -> FrameTable:
        """A table of the rows at ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=np.int64)
        return FrameTable(
            tuple(self.frame[i] for i in idx),
            self.time_s[idx],
            self.lat[idx],
            self.lon[idx],
            self.alt_m[idx],
            self.yaw_deg[idx],
            {k: v[idx] for k, v in self.extra.items()},
        )

    @property
    def yaw_unknown(self) -> NDArray[np.bool_]:
        """(N,) True where the heading is unknown: ``yaw_source`` is ``unknown`` and
        ``yaw_deg`` is empty (NaN). Such frames are valid; a localiser starts them with
        every heading possible."""
        sources = self.extra.get("yaw_source")
        if sources is None:
            return np.zeros(len(self), dtype=bool)
        marked = np.asarray([str(v) == YAW_UNKNOWN for v in sources], dtype=bool)
        return marked & ~np.isfinite(self.yaw_deg)

    def validation_issues(self) -> list[RowIssue]:
        """Semantic problems, with the file line of each row (header = line 1): names,
        finite values in their ranges, increasing times, and the physical limits of
        :mod:`mafs_tools.dataset.plausible` (height, speed and climb between rows, the
        odometry columns' steps)."""
        issues: list[RowIssue] = []
        if len(self) == 0:
            issues.append(RowIssue(1, "no frames listed"))
        seen: dict[str, int] = {}
        for i in range(len(self)):
            issues.extend(self._row_issues(i, seen))
        issues.extend(self._motion_issues())
        issues.extend(self._odometry_issues())
        issues.sort(key=lambda issue: issue.line)
        return issues

    def _row_issues(self, i: int, seen: dict[str, int]) -> list[RowIssue]:
        """The problems of row ``i`` on its own (``seen``: frame name -> its first line)."""
        line, name, issues = i + 2, self.frame[i], []
        if not name:
            issues.append("empty frame name")
        elif not is_bare_name(name):
            issues.append(
                f"frame name {name!r} is not a bare file name inside route/ (no folders, no '..')"
            )
        elif name in seen:
            issues.append(f"frame {name} listed twice (first on line {seen[name]})")
        else:
            seen[name] = line
        yaw_unknown = bool(self.yaw_unknown[i])
        for column in ("time_s", "lat", "lon", "alt_m", "yaw_deg"):
            skipped = column == "yaw_deg" and yaw_unknown
            if not skipped and not math.isfinite(float(getattr(self, column)[i])):
                issues.append(f"{column} is not a finite number")
        if not -90 <= self.lat[i] <= 90:
            issues.append(f"lat {self.lat[i]} outside [-90, 90]")
        if not -180 <= self.lon[i] <= 180:
            issues.append(f"lon {self.lon[i]} outside [-180, 180]")
        if not yaw_unknown and not 0 <= self.yaw_deg[i] < 360:
            issues.append(f"yaw_deg {self.yaw_deg[i]} outside [0, 360)")
        if self.alt_m[i] <= 0:
            issues.append(f"alt_m {self.alt_m[i]} is not above the ground")
        elif self.alt_m[i] > MAX_ALTITUDE_M:
            issues.append(f"alt_m {altitude_problem(float(self.alt_m[i]))}")
        if i > 0 and not self.time_s[i] > self.time_s[i - 1]:
            issues.append(
                f"time_s {self.time_s[i]} does not increase (previous row {self.time_s[i - 1]})"
            )
        return [RowIssue(line, message) for message in issues]

    def _motion_issues(self) -> list[RowIssue]:
        """Rows reached from the previous one faster than a UAV can fly or climb."""
        if len(self) < 2:
            return []
        seconds = np.diff(self.time_s)
        distance = ground_distances_m(self.lat, self.lon)
        climb = np.abs(np.diff(self.alt_m))
        kidnapped = np.asarray(self.extra.get(KIDNAPPED_COLUMN, np.zeros(len(self))), dtype=float)
        issues = []
        for i in range(1, len(self)):
            dt = float(seconds[i - 1])
            if kidnapped[i] == 1:
                continue
            if too_fast(float(distance[i - 1]), dt, MAX_SPEED_MPS):
                message = jump_message(float(distance[i - 1]), dt, "moves")
                issues.append(RowIssue(i + 2, f"{message} from the previous row"))
            elif too_fast(float(climb[i - 1]), dt, MAX_CLIMB_MPS):
                issues.append(
                    RowIssue(
                        i + 2,
                        f"alt_m changes {climb[i - 1]:,.1f} m in {dt:.3g} s from the previous "
                        f"row (no UAV climbs faster than {MAX_CLIMB_MPS:g} m/s)",
                    )
                )
        return issues

    def _odometry_issues(self) -> list[RowIssue]:
        """The ``odom_*`` columns into every frame but the first: finite, and steps a UAV
        can make in the time between the rows."""
        present = [name for name in ODOMETRY_COLUMNS if name in self.extra]
        issues = []
        for i in range(1, len(self)):
            values = {name: float(self.extra[name][i]) for name in present}
            bad = [name for name, value in values.items() if not math.isfinite(value)]
            if bad:
                issues.append(RowIssue(i + 2, f"{', '.join(bad)}: not a finite number"))
                continue
            dt = float(self.time_s[i] - self.time_s[i - 1])
            step = math.hypot(values.get("odom_forward_m", 0.0), values.get("odom_right_m", 0.0))
            if too_fast(step, dt, MAX_SPEED_MPS):
                issues.append(RowIssue(i + 2, jump_message(step, dt, "the odometry step is")))
            elif too_fast(abs(values.get("odom_dalt_m", 0.0)), dt, MAX_CLIMB_MPS):
                issues.append(
                    RowIssue(
                        i + 2,
                        f"odom_dalt_m {values['odom_dalt_m']:g} m in {dt:.3g} s (no UAV "
                        f"climbs faster than {MAX_CLIMB_MPS:g} m/s)",
                    )
                )
        return issues


# ----------------------------------------------------------------------------- telemetry.csv


def parse_telemetry_csv(path: str | os.PathLike[str]) -> tuple[FrameTable | None, list[RowIssue]]:
    """Parse ``telemetry.csv`` collecting every problem instead of stopping at the first.

    Returns the table (``None`` when the header makes it unreadable) and the issues,
    structural and semantic. Readers that need a valid table use :func:`read_telemetry_csv`.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "telemetry.csv")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        return None, [RowIssue(1, "not a UTF-8 text file")]
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        return None, [RowIssue(1, "empty file: expected a header row")]
    header = [h.strip() for h in header]
    if tuple(header[: len(REQUIRED_COLUMNS)]) != REQUIRED_COLUMNS:
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        detail = f"missing {', '.join(missing)}" if missing else "wrong order"
        return None, [
            RowIssue(1, f"header must start with {','.join(REQUIRED_COLUMNS)} ({detail})")
        ]
    issues: list[RowIssue] = []
    columns: dict[str, list[float | str]] = {name: [] for name in header}
    for line, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            issues.append(RowIssue(line, f"{len(row)} fields, header has {len(header)}"))
            continue
        for name, cell in zip(header, row, strict=True):
            cell = cell.strip()
            if name in TEXT_COLUMNS:
                columns[name].append(cell)
                continue
            try:
                columns[name].append(float(cell) if cell else math.nan)
            except ValueError:
                issues.append(RowIssue(line, f"{name} is not a number: {cell!r}"))
                columns[name].append(math.nan)
            if not cell and name in REQUIRED_COLUMNS:
                unknown_yaw = name == "yaw_deg" and _cell(header, row, "yaw_source") == YAW_UNKNOWN
                if not unknown_yaw:
                    issues.append(RowIssue(line, f"{name} is empty"))
    table = FrameTable.build(
        frame=[str(f) for f in columns["frame"]],
        time_s=columns["time_s"],
        lat=columns["lat"],
        lon=columns["lon"],
        alt_m=columns["alt_m"],
        yaw_deg=columns["yaw_deg"],
        extra={name: columns[name] for name in header if name not in REQUIRED_COLUMNS},
    )
    issues.extend(_new_issues(table.validation_issues(), issues))
    issues.sort(key=lambda issue: issue.line)
    return table, issues


def _new_issues(found: list[RowIssue], reported: list[RowIssue]) -> list[RowIssue]:
    """``found`` less the "not a finite number" of a cell already ``reported`` as empty or
    not a number (one problem, one finding)."""
    cells = {(issue.line, issue.message.split()[0]) for issue in reported}
    return [
        issue
        for issue in found
        if not ("finite" in issue.message and (issue.line, issue.message.split()[0]) in cells)
    ]


def _cell(header: list[str], row: list[str], name: str) -> str:
    return row[header.index(name)].strip() if name in header else ""


def read_telemetry_csv(path: str | os.PathLike[str]) -> FrameTable:
    """Read and validate ``telemetry.csv``; raises :class:`DatasetError` on any problem."""
    table, issues = parse_telemetry_csv(path)
    if issues or table is None:
        first = issues[0]
        more = f" (and {len(issues) - 1} more problems)" if len(issues) > 1 else ""
        raise DatasetError(f"{path}:{first.line}: {first.message}{more}; run 'mafs check'")
    return table


def _format_value(value: object) -> str:
    if isinstance(value, (float, np.floating)):
        return "" if math.isnan(value) else repr(float(value))
    return str(value)


def write_telemetry_csv(path: str | os.PathLike[str], table: FrameTable) -> Path:
    """Write ``telemetry.csv`` atomically (required columns first, then ``extra``)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    names = list(REQUIRED_COLUMNS) + list(table.extra)
    writer.writerow(names)
    for i in range(len(table)):
        row: list[object] = [
            table.frame[i],
            round(float(table.time_s[i]), 6),
            round(float(table.lat[i]), 9),
            round(float(table.lon[i]), 9),
            round(float(table.alt_m[i]), 4),
            round(float(table.yaw_deg[i]), 4) % 360.0,
        ]
        row.extend(table.extra[name][i] for name in table.extra)
        writer.writerow([_format_value(v) for v in row])
    return atomic_write_text(path, buffer.getvalue())


# ----------------------------------------------------------------------------- gps.txt


def read_gps_txt(path: str | os.PathLike[str], frame_interval_s: float = 1.0) -> FrameTable:
    """Read the legacy MAFS ``gps.txt``: ``<file> <lon> <lat> <height> <yaw>`` per line.

    The columns are read as the MAFS reference code reads them (longitude first). The
    file has no times, so frame ``i`` gets ``time_s = i * frame_interval_s``.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "gps.txt")
    names: list[str] = []
    values: list[list[float]] = []
    for line, text in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1):
        parts = text.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise DatasetError(
                f"{path}:{line}: expected '<file> <lon> <lat> <height> <yaw>', "
                f"got {len(parts)} fields"
            )
        try:
            values.append([float(p) for p in parts[1:]])
        except ValueError:
            raise DatasetError(f"{path}:{line}: lon, lat, height and yaw must be numbers") from None
        if not is_bare_name(parts[0]):
            raise DatasetError(
                f"{path}:{line}: frame name {parts[0]!r} is not a bare file name inside route/"
            )
        names.append(parts[0])
    if not names:
        raise DatasetError(f"{path}: no frames listed")
    arr = np.asarray(values, dtype=np.float64)
    return FrameTable.build(
        frame=names,
        time_s=np.arange(len(names)) * frame_interval_s,
        lat=arr[:, 1],
        lon=arr[:, 0],
        alt_m=arr[:, 2],
        yaw_deg=np.mod(arr[:, 3], 360.0),
    )


def write_gps_txt(path: str | os.PathLike[str], table: FrameTable) -> Path:
    """Write the legacy ``gps.txt`` (longitude first, as the MAFS reference code reads it)."""
    lines = [
        f"{table.frame[i]} {table.lon[i]:.9f} {table.lat[i]:.9f} {table.alt_m[i]:.3f} "
        f"{table.yaw_deg[i]:.3f}"
        for i in range(len(table))
    ]
    return atomic_write_text(path, "\n".join(lines) + "\n")
