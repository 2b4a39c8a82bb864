"""Online localisation: frames in as they arrive, one position fix out per processed frame.

The loop (:func:`run_online`) is the offline filter fed by a live source. A frame goes
through two stages: *prepare* (segmentation, or the grey image of an RGB method) in a
worker thread, and *localise* (the odometry since the last processed frame, one filter
step, the fix) in the caller's thread, so that the segmenter and the filter overlap.
Between the source and each stage sits a one-frame mailbox: a frame that arrives while
the previous one is still in its stage replaces it there (latest frame wins; it is
counted as dropped, never queued). In ``every_frame`` mode the mailboxes block instead
and nothing is dropped: a replay then gives exactly the offline trajectory.

A fix is *valid* only while the filter declares one place (converged, one mode, the
view consistent); its horizontal accuracy grows with the spread of that place's
particles (:func:`horizontal_accuracy_m`). Nothing here reads ground truth.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from localization.estimate import ModeCovariance
from localization.filter import ParticleFilter, StepResult
from localization.maps import SemanticMap
from localization.motion import Odometry
from localization.state import Measurement, YawPrior
from localization.trajectory import FrameEstimate
from mafs_tools.masks import Mask

_log = logging.getLogger(__name__)

ACCURACY_SPREAD_FACTOR = 2.5
"""Horizontal accuracy = this many times the fix's particle spread (RMS radius), at
least :data:`ACCURACY_FLOOR_M`: chosen so that it covers the true error of >= 90 % of
the valid fixes on the bench suites (``benchmarks/run_latency.py`` measures it)."""
ACCURACY_FLOOR_M = 3.0
"""The smallest horizontal accuracy a fix claims, metres (the map's own registration
error is of this order)."""
NO_FIX_ACCURACY_M = 9999.0
"""Accuracy reported with a fix that is not valid, metres."""

T = TypeVar("T")


@dataclass(frozen=True)
class CapturedFrame:
    """One frame as a source delivers it.

    ``sequence``: its number in the source (0, 1, ...; dropped frames keep theirs);
    ``time_s``: capture time on the telemetry's clock, seconds (what the odometry is
    read at); ``received_s``: ``time.monotonic()`` when it was captured or arrived (the
    origin of its latency); ``image``: (H, W, 3) uint8 RGB."""

    sequence: int
    name: str
    time_s: float
    received_s: float
    image: NDArray[np.uint8]


class FrameSource(Protocol):
    """Frames in capture order; a live source drops what the loop is too slow to take
    (counted in ``dropped``) and skips frames it cannot decode (``bad``)."""

    def __iter__(self) -> Iterator[CapturedFrame]: ...
    @property
    def dropped(self) -> int: ...
    @property
    def bad(self) -> int: ...
    def close(self) -> None: ...


class MotionSource(Protocol):
    """Odometry between two frames, from whatever the aircraft measures besides the camera."""

    def odometry(self, previous: CapturedFrame | None, frame: CapturedFrame) -> Odometry | None:
        """Motion from ``previous`` (None: the first frame, no motion) to ``frame``."""
        ...

    def heading_deg(self, frame: CapturedFrame) -> float | None:
        """The compass heading the aircraft reports at ``frame``, degrees clockwise from
        north (a sensor reading, like the odometry); None where it has none."""
        ...


@dataclass(frozen=True)
class Fix:
    """One position fix: WGS 84 degrees, metres above the mapped ground, degrees
    clockwise from north. ``valid``: the filter declares one place (else a receiver
    must treat it as no fix); ``accuracy_m``: horizontal accuracy (1-sigma-like radius
    that covers >= 90 % of true errors, see :data:`ACCURACY_SPREAD_FACTOR`);
    ``latency_s``: from the frame's arrival to the fix being handed to the sinks."""

    sequence: int
    frame: str
    time_s: float
    lat: float
    lon: float
    alt_m: float
    yaw_deg: float
    accuracy_m: float
    valid: bool
    converged: bool
    modes: int
    particles: int
    latency_s: float
    covariance: ModeCovariance | None = None
    """How the particles of the place the fix declares spread (None: not a valid fix)."""

    def to_json(self) -> dict[str, object]:
        """The fix as one JSON object (``--jsonl``), rounded to what it means."""
        return {
            "sequence": self.sequence,
            "frame": self.frame,
            "time_s": round(self.time_s, 3),
            "lat": round(self.lat, 8),
            "lon": round(self.lon, 8),
            "alt_m": round(self.alt_m, 2),
            "yaw_deg": round(self.yaw_deg, 2),
            "accuracy_m": round(self.accuracy_m, 2),
            "valid": self.valid,
            "converged": self.converged,
            "modes": self.modes,
            "particles": self.particles,
            "latency_ms": round(self.latency_s * 1000, 1),
        }


class FixSink(Protocol):
    """Where fixes go (MAVLink, NMEA, JSON lines, ...)."""

    def send(self, fix: Fix) -> None: ...
    def close(self) -> None: ...


def horizontal_accuracy_m(spread_m: float) -> float:
    """The horizontal accuracy a fix of particle spread ``spread_m`` (metres) claims."""
    if not math.isfinite(spread_m):
        return NO_FIX_ACCURACY_M
    return max(ACCURACY_FLOOR_M, ACCURACY_SPREAD_FACTOR * spread_m)


def is_valid_fix(result: StepResult) -> bool:
    """Whether a step's estimate may be sent as a fix: converged on a single mode and
    not judged inconsistent by the wrong-mode detector."""
    estimate = result.estimate
    return bool(estimate.converged and estimate.mode_count <= 1 and not result.inconsistent)


@dataclass
class OnlineCounters:
    """What a run saw: frames ``processed``, ``dropped`` (by the source or a stage) and
    ``bad`` (not decodable, or a measurement that failed), and each processed frame's
    latency (seconds)."""

    processed: int = 0
    dropped: int = 0
    bad: int = 0
    latencies_s: list[float] = field(default_factory=list)

    def latency_ms(self, quantile: float) -> float:
        """A latency quantile in milliseconds (NaN before any frame)."""
        if not self.latencies_s:
            return math.nan
        return float(np.quantile(np.asarray(self.latencies_s), quantile) * 1000)


@dataclass(frozen=True)
class OnlineRun:
    """A finished online run: the estimate of each processed frame (for the run folder),
    the fixes sent, and the counters."""

    estimates: list[FrameEstimate]
    fixes: list[Fix]
    counters: OnlineCounters


class Mailbox(Generic[T]):
    """A one-item hand-over between two threads. ``put`` replaces an item not yet taken
    (and returns True: one was dropped) unless ``blocking``, where it waits for the taker
    first. After ``close`` the taker gets what is left, then None."""

    def __init__(self, blocking: bool) -> None:
        self._blocking = blocking
        self._item: T | None = None
        self._closed = False
        self._changed = threading.Condition()

    def put(self, item: T, stop: threading.Event) -> bool:
        with self._changed:
            while self._blocking and self._item is not None and not stop.is_set():
                self._changed.wait(0.05)
            dropped = self._item is not None
            self._item = item
            self._changed.notify_all()
            return dropped

    def take(self, stop: threading.Event) -> T | None:
        with self._changed:
            while self._item is None and not self._closed and not stop.is_set():
                self._changed.wait(0.05)
            item, self._item = self._item, None
            self._changed.notify_all()
            return item

    def close(self) -> None:
        with self._changed:
            self._closed = True
            self._changed.notify_all()


@dataclass(frozen=True)
class Prepared:
    """A frame with what its measurement needs (a mask or a grey image)."""

    frame: CapturedFrame
    data: Mask
    """A mask (class ids or a soft mask) or, for an RGB method, a (H, W) grey image."""


class OnlineLocalizer:
    """The filter, its map and a measurement of prepared data: one :meth:`step` per frame.

    ``measure(data)``: the measurement of a frame's prepared data (an SWA mask, or a grey
    image for an RGB method); ``frame_estimate``: how a step becomes a
    :class:`~localization.trajectory.FrameEstimate` (the offline run's own function)."""

    def __init__(
        self,
        pf: ParticleFilter,
        semantic_map: SemanticMap,
        measure: Callable[[Mask], Measurement],
        yaw_prior_deg: float | None = None,
    ) -> None:
        self.pf = pf
        self.semantic_map = semantic_map
        self.measure = measure
        self.yaw_prior_deg = yaw_prior_deg
        """1-sigma of the compass heading prior, degrees (None: headings are not used), as
        ``localize.yaw_prior_deg`` offline."""
        self.elapsed_s = 0.0

    def step(
        self, prepared: Prepared, odometry: Odometry | None, heading_deg: float | None = None
    ) -> tuple[StepResult, FrameEstimate]:
        """One filter step on ``prepared`` after ``odometry``, its yaws kept near the
        compass ``heading_deg`` when there is one (see :attr:`yaw_prior_deg`); the frame's
        estimate."""
        start = time.perf_counter()
        measurement = self.measure(prepared.data)
        if heading_deg is not None and self.yaw_prior_deg is not None:
            heading = YawPrior(heading_deg % 360.0, self.yaw_prior_deg)
            measurement = replace(measurement, heading=heading)
        result = self.pf.step(odometry, measurement)
        self.elapsed_s += time.perf_counter() - start
        frame = prepared.frame
        pose = result.estimate.mode
        lon, lat = self.semantic_map.georef.pixel_to_lonlat(pose.col, pose.row)
        estimate = FrameEstimate(
            frame=frame.name,
            time_s=frame.time_s,
            lat=float(lat),
            lon=float(lon),
            alt_m=pose.alt,
            yaw_deg=pose.yaw,
            converged=result.estimate.converged,
            spread_m=pose.spread_m,
            particle_count=result.particle_count,
            processing_s=self.elapsed_s,
            modes=result.estimate.mode_count,
            top_two_ratio=result.estimate.top_two_ratio,
            inconsistent=result.inconsistent,
        )
        return result, estimate


def make_fix(frame: CapturedFrame, result: StepResult, estimate: FrameEstimate) -> Fix:
    """The fix of one localised frame (its latency measured now)."""
    valid = is_valid_fix(result)
    return Fix(
        sequence=frame.sequence,
        frame=frame.name,
        time_s=frame.time_s,
        lat=estimate.lat,
        lon=estimate.lon,
        alt_m=estimate.alt_m,
        yaw_deg=estimate.yaw_deg,
        accuracy_m=horizontal_accuracy_m(estimate.spread_m) if valid else NO_FIX_ACCURACY_M,
        valid=valid,
        converged=estimate.converged,
        modes=estimate.modes,
        particles=estimate.particle_count,
        latency_s=time.monotonic() - frame.received_s,
        covariance=result.estimate.mode.covariance if valid else None,
    )


def _feed(
    source: FrameSource, inbox: Mailbox[CapturedFrame], stop: threading.Event, drops: list[int]
) -> None:
    """Source thread: every frame into the mailbox (replacing one not yet taken)."""
    try:
        for frame in source:
            if stop.is_set():
                break
            drops[0] += inbox.put(frame, stop)
    finally:
        inbox.close()


def _prepare(
    inbox: Mailbox[CapturedFrame],
    outbox: Mailbox[Prepared],
    prepare: Callable[[CapturedFrame], Mask],
    stop: threading.Event,
    counts: list[int],
) -> None:
    """Worker thread: segment (or convert) each frame it takes; a frame that fails is
    counted bad and skipped. ``counts``: [dropped at the hand-over, bad]."""
    try:
        while (frame := inbox.take(stop)) is not None:
            try:
                data = prepare(frame)
            except Exception as exc:  # a bad frame is skipped and counted, never fatal
                counts[1] += 1
                _log.warning("frame %s skipped: %s", frame.name, exc)
                continue
            counts[0] += outbox.put(Prepared(frame, data), stop)
    finally:
        outbox.close()


def run_online(
    source: FrameSource,
    motion: MotionSource,
    prepare: Callable[[CapturedFrame], Mask],
    localizer: OnlineLocalizer,
    sinks: Sequence[FixSink],
    stop: threading.Event,
    every_frame: bool = False,
    max_frames: int | None = None,
    on_fix: Callable[[Fix], None] | None = None,
) -> OnlineRun:
    """Localise frames from ``source`` until it ends, ``stop`` is set or ``max_frames``
    were processed; each fix goes to every sink as soon as it is made.

    ``prepare(frame)``: a frame -> what the measurement needs (its mask or grey image; run
    in a worker thread); ``every_frame``: block instead of dropping (replays)."""
    inbox: Mailbox[CapturedFrame] = Mailbox(blocking=every_frame)
    ready: Mailbox[Prepared] = Mailbox(blocking=every_frame)
    source_drops, stage_counts = [0], [0, 0]
    threads = [
        threading.Thread(target=_feed, args=(source, inbox, stop, source_drops), daemon=True),
        threading.Thread(
            target=_prepare, args=(inbox, ready, prepare, stop, stage_counts), daemon=True
        ),
    ]
    for thread in threads:
        thread.start()
    counters = OnlineCounters()
    estimates: list[FrameEstimate] = []
    fixes: list[Fix] = []
    previous: CapturedFrame | None = None
    try:
        while (prepared := ready.take(stop)) is not None:
            odometry = motion.odometry(previous, prepared.frame)
            heading_deg = motion.heading_deg(prepared.frame)
            result, estimate = localizer.step(prepared, odometry, heading_deg)
            fix = make_fix(prepared.frame, result, estimate)
            for sink in sinks:
                sink.send(fix)
            previous = prepared.frame
            counters.processed += 1
            counters.latencies_s.append(fix.latency_s)
            estimates.append(estimate)
            fixes.append(fix)
            if on_fix is not None:
                on_fix(fix)
            if max_frames is not None and counters.processed >= max_frames:
                break
    finally:
        stop.set()
        source.close()
        for thread in threads:
            thread.join(timeout=5)
    counters.dropped = source.dropped + source_drops[0] + stage_counts[0]
    counters.bad = source.bad + stage_counts[1]
    return OnlineRun(estimates, fixes, counters)
