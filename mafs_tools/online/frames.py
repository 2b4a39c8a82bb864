"""Frame sources of ``mafs run``: a recorded route or a video played at its real rate
(``speed`` times faster), a live camera or network stream, a folder being filled.

Each is an iterable of :class:`localization.online.CapturedFrame`; the loop's mailbox
drops the frames it has no time for (latest frame wins), so a source never waits for the
loop, except in ``every_frame`` mode, where it is not paced at all.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization.online import CapturedFrame
from mafs_tools.dataset import RouteDir
from mafs_tools.errors import InputError, MafsError
from mafs_tools.online.link import Backoff

_log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


class _Paced:
    """Shared state of a source: its stop event, pacing and counters."""

    def __init__(self, speed: float | None) -> None:
        if speed is not None and not speed > 0:
            raise InputError(f"--speed {speed}: must be > 0")
        self.speed = speed
        """None: not paced (every frame as fast as the loop takes it)."""
        self._stop = threading.Event()
        self._start: float | None = None
        self._first_media_s = 0.0
        self.dropped = 0
        self.bad = 0

    def wait_until(self, media_s: float) -> float:
        """Sleep until a frame of media time ``media_s`` is due; its arrival time
        (``time.monotonic()``)."""
        now = time.monotonic()
        if self.speed is None:
            return now
        if self._start is None:
            self._start, self._first_media_s = now, media_s
        due = self._start + (media_s - self._first_media_s) / self.speed
        if due > now:
            self._stop.wait(due - now)
        return max(due, now) if due > now else now

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def close(self) -> None:
        self._stop.set()


class RouteFrames(_Paced):
    """A route's frames at their telemetry times (``time_s``), ``speed`` times faster
    than they were flown (None: as fast as they are taken). ``sequence`` is the row."""

    def __init__(self, route: RouteDir, speed: float | None = 1.0) -> None:
        super().__init__(speed)
        self.route = route

    def __iter__(self) -> Iterator[CapturedFrame]:
        frames = self.route.frames
        for index in range(len(frames)):
            if self.stopped:
                return
            time_s = float(frames.time_s[index])
            try:
                image = self.route.read_frame(index)
            except MafsError as exc:
                self.bad += 1
                _log.warning("%s: skipped (%s)", frames.frame[index], exc)
                continue
            arrived = self.wait_until(time_s)
            if self.stopped:
                return
            yield CapturedFrame(index, frames.frame[index], time_s, arrived, image)


def _capture_size(capture: Any) -> tuple[int, int] | None:
    """(width, height) pixels an OpenCV capture reports (None: unknown)."""
    import cv2

    width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    return (width, height) if width > 0 and height > 0 else None


def _rgb(bgr: Any) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB of an OpenCV BGR frame."""
    return np.ascontiguousarray(np.asarray(bgr, dtype=np.uint8)[..., ::-1])


class VideoFrames(_Paced):
    """A video file decoded at its own frame times (``time_s``: the frame's presentation
    time plus ``time_offset_s``), ``speed`` times faster than real time."""

    def __init__(self, path: Path, speed: float | None = 1.0, time_offset_s: float = 0.0) -> None:
        super().__init__(speed)
        import cv2

        self.path = path
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise InputError(f"{path}: not a video this machine can decode")
        self._offset = time_offset_s
        self.size = _capture_size(self._capture)

    def __iter__(self) -> Iterator[CapturedFrame]:
        import cv2

        sequence = 0
        while not self.stopped:
            ok, bgr = self._capture.read()
            if not ok:
                return
            media_s = float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            arrived = self.wait_until(media_s)
            name = f"{self.path.stem}-{sequence:06d}"
            yield CapturedFrame(sequence, name, media_s + self._offset, arrived, _rgb(bgr))
            sequence += 1

    def close(self) -> None:
        super().close()
        self._capture.release()


class StreamFrames(_Paced):
    """A live camera or network stream (``rtsp://``, ``udp://``, ``http://``, a device
    number): frames are stamped by ``clock`` when they arrive. A lost stream is
    reported and reopened with back-off (:class:`~mafs_tools.online.link.Backoff`) until the run stops."""

    def __init__(self, url: str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(None)
        self.url = url
        self._clock = clock
        self._capture = self._open()
        if self._capture is None:
            raise InputError(f"--source {url}: cannot open the stream")
        self.size = _capture_size(self._capture)

    def _open(self) -> object | None:
        import cv2

        target: str | int = int(self.url) if self.url.isdigit() else self.url
        capture = cv2.VideoCapture(target)
        return capture if capture.isOpened() else None

    def __iter__(self) -> Iterator[CapturedFrame]:
        sequence, backoff = 0, Backoff()
        while not self.stopped:
            ok, bgr = self._capture.read() if self._capture is not None else (False, None)  # type: ignore[attr-defined]
            if not ok:
                wait = backoff.next_s()
                _log.warning("%s: stream lost; reopening in %.0f s", self.url, wait)
                self._stop.wait(wait)
                self._capture = self._open()
                continue
            backoff.reset()
            stamp = self._clock()
            yield CapturedFrame(
                sequence, f"stream-{sequence:06d}", stamp, time.monotonic(), _rgb(bgr)
            )
            sequence += 1

    def close(self) -> None:
        super().close()
        if self._capture is not None:
            self._capture.release()  # type: ignore[attr-defined]


class FolderFrames(_Paced):
    """The images of a folder in name order, stamped by ``clock`` when read; with
    ``watch``, images added later are taken as they appear (a file is taken once its size
    has stopped changing) until the run stops."""

    def __init__(
        self,
        folder: Path,
        watch: bool = False,
        poll_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(None)
        if not folder.is_dir():
            raise InputError(f"--source {folder}: not a folder")
        self.folder, self.watch, self.poll_s, self._clock = folder, watch, poll_s, clock
        self.size: tuple[int, int] | None = None
        """(width, height) of the first image there now (None: none yet)."""
        images = [p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
        if images:
            from mafs_tools.dataset.labels import image_size

            self.size = image_size(images[0])

    def _ready(self, seen: set[str], sizes: dict[str, int]) -> list[Path]:
        """New images whose size is the same as at the last poll (not being written)."""
        ready = []
        for path in sorted(self.folder.iterdir()):
            if path.name in seen or path.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            if path.name.startswith("."):
                continue
            size = path.stat().st_size
            if not self.watch or sizes.get(path.name) == size:
                ready.append(path)
            sizes[path.name] = size
        return ready

    def __iter__(self) -> Iterator[CapturedFrame]:
        from mafs_tools.dataset.labels import decode_image

        seen: set[str] = set()
        sizes: dict[str, int] = {}
        sequence = 0
        while not self.stopped:
            for path in self._ready(seen, sizes):
                seen.add(path.name)
                try:
                    image = decode_image(path)
                    image = (
                        np.repeat(image[..., None], 3, axis=2)
                        if image.ndim == 2
                        else image[..., :3]
                    )
                except (MafsError, OSError) as exc:
                    self.bad += 1
                    _log.warning("%s: skipped (%s)", path, exc)
                    continue
                yield CapturedFrame(sequence, path.name, self._clock(), time.monotonic(), image)
                sequence += 1
            if not self.watch:
                return
            self._stop.wait(self.poll_s)
