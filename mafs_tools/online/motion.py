"""Motion sources of ``mafs run``: the odometry between two processed frames.

- :class:`RecordedOdometry`: a route's own per-frame odometry (its ``odom_*`` columns or
  telemetry position deltas, as ``mafs localize`` reads them), composed over the frames
  the loop dropped; with nothing dropped it is exactly the offline odometry.
- :class:`TrackMotion`: a track of local positions, heights and headings sampled in time
  (a video's SRT or flight log, or MAVLink), interpolated at the two frames' times; each
  quantity may come from several sources, in an order of preference.
- :class:`mafs_tools.online.mavlink.MavlinkMotion`: that track filled live from MAVLink.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from localization.motion import Odometry
from localization.online import CapturedFrame
from mafs_tools.geo import angle_difference_deg, body_to_east_north, east_north_to_body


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


TRACK = "track"
"""The source name of a track with one source per quantity (an SRT or a flight log)."""
STALE_S = 1.0
"""A source whose latest sample is older than this before a frame no longer spans it
(seconds): a preferred source that went silent gives way to the next."""
KEEP_S = 2.0
"""Samples older than this before the frame a step ends at are forgotten (seconds), all but
the last of them: the next step starts at that frame, so nothing earlier is asked for
again, and a long flight's track stays as long as a few seconds of telemetry."""


@dataclass
class Series:
    """Samples of one quantity from one source in time order: ``times`` (s) and
    ``values`` (one tuple per sample)."""

    times: list[float] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)

    def add(self, time_s: float, *values: float) -> None:
        """One sample, put in its place in time (a datagram that arrives late, or a link
        that replays its track, fills the gap); a time already held keeps its sample."""
        index = bisect.bisect_left(self.times, time_s)
        if index < len(self.times) and self.times[index] == time_s:
            return
        self.times.insert(index, time_s)
        self.values.insert(index, values)

    def forget_before(self, time_s: float) -> None:
        """Drop the samples before ``time_s`` but the last of them (the one interpolation
        and :meth:`spans` at ``time_s`` still read)."""
        last_before = bisect.bisect_left(self.times, time_s) - 1
        if last_before > 0:
            del self.times[:last_before], self.values[:last_before]

    def spans(self, start_s: float, end_s: float) -> bool:
        """Whether the samples start by ``start_s`` and go on until at most
        :data:`STALE_S` before ``end_s``."""
        return bool(self.times) and self.times[0] <= start_s and self.times[-1] >= end_s - STALE_S

    def at(self, time_s: float, angle: bool = False) -> tuple[float, ...]:
        """The values linearly interpolated at ``time_s`` (held beyond the ends);
        ``angle``: degrees, interpolated the short way round and returned in [0, 360)."""
        i = bisect.bisect_right(self.times, time_s)
        if i == 0 or i == len(self.times):
            return self.values[max(i - 1, 0)]
        t0, t1 = self.times[i - 1], self.times[i]
        share = (time_s - t0) / (t1 - t0)
        before, after = self.values[i - 1], self.values[i]
        if angle:
            return tuple((a + share * float(angle_difference_deg(b, a))) % 360.0
                         for a, b in zip(before, after, strict=True))  # fmt: skip
        return tuple(a + share * (b - a) for a, b in zip(before, after, strict=True))


@dataclass
class StepSeries(Series):
    """Changes of a quantity measured over intervals (a displacement that a flow sensor
    integrates): ``times`` are the intervals' ends, ``starts`` their starts, ``values``
    their changes, in time order; the quantity at a time (:meth:`at`) is the sum of the
    changes until then, each spread evenly over its interval and none between intervals
    (nothing was measured there), from 0 at the first interval's start."""

    starts: list[float] = field(default_factory=list)
    forgotten: tuple[float, ...] = ()
    """The sum of the changes :meth:`forget_before` dropped."""
    first_s: float = math.inf
    """The earliest start of an interval ever held (where the sum starts)."""
    forgotten_until_s: float = -math.inf
    """The end of the last interval :meth:`forget_before` dropped."""

    def add_step(self, start_s: float, end_s: float, *changes: float) -> bool:
        """One interval's change, put in its place by its end (a datagram that arrives
        late fills its gap); an end already held, or one no later than an interval
        forgotten (a replay), keeps what is held. Returns whether it was added."""
        index = bisect.bisect_left(self.times, end_s)
        held = index < len(self.times) and self.times[index] == end_s
        if held or end_s <= self.forgotten_until_s:
            return False
        self.times.insert(index, end_s)
        self.starts.insert(index, min(start_s, end_s))
        self.values.insert(index, changes)
        self.first_s = min(self.first_s, start_s)
        self.forgotten = self.forgotten or tuple(0.0 for _ in changes)
        return True

    def forget_before(self, time_s: float) -> None:
        """Drop the intervals that end before ``time_s`` but the last of them, their
        changes kept in :attr:`forgotten` (the sum at ``time_s`` and later stays)."""
        last_before = bisect.bisect_left(self.times, time_s) - 1
        if last_before > 0:
            dropped = zip(*self.values[:last_before], strict=True)
            self.forgotten = tuple(
                f + math.fsum(c) for f, c in zip(self.forgotten, dropped, strict=True)
            )
            self.forgotten_until_s = self.times[last_before - 1]
            del self.times[:last_before], self.starts[:last_before], self.values[:last_before]

    def spans(self, start_s: float, end_s: float) -> bool:
        """Whether the intervals start by ``start_s`` and go on until at most
        :data:`STALE_S` before ``end_s``."""
        return bool(self.times) and self.first_s <= start_s and self.times[-1] >= end_s - STALE_S

    def at(self, time_s: float, angle: bool = False) -> tuple[float, ...]:
        """The sum of the changes until ``time_s`` (an interval that ``time_s`` falls in
        counts by the share of it that has passed; ``angle`` is not for steps)."""
        total = list(self.forgotten)
        for start, end, change in zip(self.starts, self.times, self.values, strict=True):
            if time_s <= start:
                continue
            share = 1.0 if time_s >= end else (time_s - start) / (end - start)
            total = [t + share * c for t, c in zip(total, change, strict=True)]
        return tuple(total)


def pick(series: Sequence[Series], start_s: float, end_s: float) -> Series | None:
    """The first of ``series`` (in order of preference) whose samples span
    [``start_s``, ``end_s``] (:meth:`Series.spans`); failing that the first with any
    sample; None if all are empty."""
    for candidate in series:
        if candidate.spans(start_s, end_s):
            return candidate
    return next((candidate for candidate in series if candidate.times), None)


class TrackMotion:
    """A local track: east/north (m, from any fixed origin), height (m) and heading (deg
    clockwise from north) sampled in time (s) and interpolated at the frames' times.

    Each quantity may come from several sources, named in order of preference
    (``horizontal``, ``height``, ``heading``); a step uses the first source whose samples
    span both frames' times (:func:`pick`), so one step never mixes two sources' origins.
    The horizontal sources named in ``stepped`` measure displacements over intervals
    instead of positions (:meth:`add_horizontal_step`, :class:`StepSeries`).
    Each :meth:`odometry` forgets the samples more than :data:`KEEP_S` before the frame it
    ends at (frames come in time order), so the track is bounded however long the flight."""

    def __init__(
        self,
        horizontal: Sequence[str] = (TRACK,),
        height: Sequence[str] = (TRACK,),
        heading: Sequence[str] = (TRACK,),
        stepped: Sequence[str] = (),
    ) -> None:
        self._lock = threading.Lock()
        self._horizontal = {
            name: StepSeries() if name in stepped else Series() for name in horizontal
        }
        self._height = {name: Series() for name in height}
        self._heading = {name: Series() for name in heading}

    def add_position(
        self, time_s: float, east_m: float, north_m: float, alt_m: float, source: str = TRACK
    ) -> None:
        """A horizontal position and a height from one source."""
        self.add_horizontal(time_s, east_m, north_m, source)
        self.add_height(time_s, alt_m, source)

    def add_horizontal(self, time_s: float, east_m: float, north_m: float, source: str) -> None:
        """A horizontal position (a source not among the track's horizontal ones: ignored)."""
        with self._lock:
            if source in self._horizontal:
                self._horizontal[source].add(time_s, east_m, north_m)

    def add_horizontal_step(
        self, start_s: float, end_s: float, east_m: float, north_m: float, source: str
    ) -> bool:
        """A horizontal displacement measured over [``start_s``, ``end_s``] by a ``stepped``
        source (:meth:`StepSeries.add_step`); whether it was added."""
        with self._lock:
            series = self._horizontal.get(source)
            if not isinstance(series, StepSeries):
                return False
            return series.add_step(start_s, end_s, east_m, north_m)

    def add_height(self, time_s: float, alt_m: float, source: str) -> None:
        with self._lock:
            self._height[source].add(time_s, alt_m)

    def add_heading(self, time_s: float, yaw_deg: float, source: str = TRACK) -> None:
        with self._lock:
            self._heading[source].add(time_s, yaw_deg % 360.0)

    def height_at(self, time_s: float) -> float | None:
        """The preferred height source's height at ``time_s``, metres (None before any)."""
        with self._lock:
            series = pick(list(self._height.values()), time_s, time_s)
            return None if series is None else series.at(time_s)[0]

    def heading_at(self, time_s: float) -> float | None:
        """The preferred heading source's heading at ``time_s``, degrees (None before any)."""
        with self._lock:
            series = pick(list(self._heading.values()), time_s, time_s)
            return None if series is None else series.at(time_s, angle=True)[0]

    @property
    def samples_held(self) -> int:
        """How many samples the track holds, every quantity and source together."""
        with self._lock:
            return sum(len(series.times) for series in self._all_series())

    @property
    def last_time_s(self) -> float | None:
        """The time of the latest horizontal sample, or of the latest height sample while
        no horizontal source has any (None before any): what a step ending at a frame
        waits for. Not the latest of any message: a height or heading sample past the
        frame can arrive before the horizontal one that covers it (a flow interval ending
        at the frame, say), and a step taken then would miss that interval."""
        with self._lock:
            for group in (self._horizontal.values(), self._height.values()):
                times = [s.times[-1] for s in group if s.times]
                if times:
                    return max(times)
        return None

    def heading_deg(self, frame: CapturedFrame) -> float | None:
        """The preferred heading source's heading at the frame's time (None before any)."""
        return self.heading_at(frame.time_s)

    def odometry(self, previous: CapturedFrame | None, frame: CapturedFrame) -> Odometry | None:
        """The world-frame step, turn and height change between the frames (each zero
        where no source has a sample; the body-frame step needs a heading)."""
        with self._lock:
            step = None if previous is None else self._step(previous.time_s, frame.time_s)
            for series in self._all_series():
                series.forget_before(frame.time_s - KEEP_S)
        return step

    def _all_series(self) -> list[Series]:
        return [*self._horizontal.values(), *self._height.values(), *self._heading.values()]

    def _step(self, t0: float, t1: float) -> Odometry:
        """:meth:`odometry` from ``t0`` to ``t1`` (seconds; the lock held)."""
        horizontal = pick(list(self._horizontal.values()), t0, t1)
        height = pick(list(self._height.values()), t0, t1)
        heading = pick(list(self._heading.values()), t0, t1)
        (e0, n0), (e1, n1) = (
            (horizontal.at(t0), horizontal.at(t1)) if horizontal else ((0.0, 0.0), (0.0, 0.0))
        )
        dalt = height.at(t1)[0] - height.at(t0)[0] if height else 0.0
        yaws = (heading.at(t0, angle=True)[0], heading.at(t1, angle=True)[0]) if heading else None
        if horizontal is None and height is None:
            return Odometry()
        east, north = e1 - e0, n1 - n0
        forward, right = east_north_to_body(east, north, yaws[0] if yaws else 0.0)
        return Odometry(
            forward_m=float(forward),
            right_m=float(right),
            dyaw_deg=float(angle_difference_deg(yaws[1], yaws[0])) if yaws else 0.0,
            dalt_m=dalt,
            east_m=east if horizontal else None,
            north_m=north if horizontal else None,
        )
