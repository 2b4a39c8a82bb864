"""Video decoding with bounded memory, frame by frame, with container timestamps.

PyAV rather than OpenCV: it exposes each frame's presentation timestamp (the telemetry is
interpolated there, not at ``index / fps``, which drifts with variable frame rates and
dropped frames), lets FFmpeg decode with frame and slice threads, and converts only the
frames we keep to RGB (with scaling in the same swscale pass). One decoded frame is held
at a time.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.atomic import atomic_path
from mafs_tools.errors import ConfigError, FormatError, MissingFileError

if TYPE_CHECKING:
    from av.container import InputContainer
    from av.video.frame import VideoFrame


@dataclass(frozen=True)
class VideoInfo:
    width: int
    height: int
    duration_s: float
    frames: int
    """Frame count from the container (0 when it does not say)."""
    fps: float
    codec: str


class DecodedFrame:
    """A decoded frame: index in decode order, presentation time, lazy RGB conversion."""

    __slots__ = ("_frame", "index", "time_s")

    def __init__(self, frame: VideoFrame, index: int, time_s: float) -> None:
        self._frame = frame
        self.index = index
        self.time_s = time_s

    def rgb(self, long_side: int | None = None) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB, scaled so the long side is ``long_side`` px when given."""
        frame = self._frame
        width, height = frame.width, frame.height
        if long_side and max(width, height) > long_side:
            scale = long_side / max(width, height)
            width, height = max(2, round(width * scale)), max(2, round(height * scale))
            frame = frame.reformat(width=width, height=height, format="rgb24", interpolation="AREA")
            return np.asarray(frame.to_ndarray(), dtype=np.uint8)
        return np.asarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8)

    def gray_small(self, width: int = 640) -> NDArray[np.uint8]:
        """A small grayscale copy (for sharpness and duplicate tests)."""
        frame = self._frame
        width = min(width, frame.width)
        height = max(2, round(frame.height * width / frame.width))
        gray = frame.reformat(width=width, height=height, format="gray").to_ndarray()
        return np.asarray(gray, dtype=np.uint8)


def _open(path: Path) -> InputContainer:
    import av

    if not path.is_file():
        raise MissingFileError(path, "video")
    try:
        container = av.open(str(path))
    except (av.error.InvalidDataError, av.error.FFmpegError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not a readable video ({exc})") from None
    if not container.streams.video:
        container.close()
        raise FormatError(f"{path}: has no video stream")
    return container


def probe(path: str | os.PathLike[str]) -> VideoInfo:
    """Size, duration, frame count and codec from the container header."""
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        duration = (
            float(stream.duration * stream.time_base)
            if stream.duration and stream.time_base
            else (container.duration or 0) / 1e6
        )
        rate = float(stream.average_rate or stream.guessed_rate or 0)
        return VideoInfo(
            stream.width,
            stream.height,
            duration,
            stream.frames or 0,
            rate,
            stream.codec_context.name,
        )
    finally:
        container.close()


def decode(path: str | os.PathLike[str], threads: bool = True) -> Iterator[DecodedFrame]:
    """Every frame in presentation order, with its timestamp in seconds from the start.

    Raises :class:`FormatError` when the stream is corrupt.
    """
    import av

    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        if threads:
            stream.thread_type = "AUTO"
        start = stream.start_time or 0
        base = stream.time_base or Fraction(1, 1000)
        index = 0
        try:
            for frame in container.decode(stream):
                pts = frame.pts if frame.pts is not None else frame.dts
                time_s = float((pts - start) * base) if pts is not None else float("nan")
                yield DecodedFrame(frame, index, time_s)
                index += 1
        except av.error.FFmpegError as exc:
            raise FormatError(f"{path}: corrupt video at frame {index} ({exc})") from None
        if index == 0:
            raise FormatError(f"{path}: no decodable frames")
    finally:
        container.close()


def write_video(
    path: str | os.PathLike[str],
    frames: Iterator[NDArray[np.uint8]],
    fps: float,
    codec: str = "libx264",
    crf: int = 23,
    preset: str = "veryfast",
) -> Path:
    """Encode (H, W, 3) uint8 RGB frames into an MP4, written to a temporary name first."""
    import av

    path = Path(path)
    with atomic_path(path, suffix=".part.mp4") as partial:
        _encode_into(av.open(str(partial), "w"), frames, fps, codec, crf, preset)
    return path


def _encode_into(
    container: Any,
    frames: Iterator[NDArray[np.uint8]],
    fps: float,
    codec: str,
    crf: int,
    preset: str,
) -> None:
    """Encode ``frames`` into the open PyAV output ``container``, then close it."""
    import av

    stream: av.VideoStream | None = None
    try:
        for rgb in frames:
            if stream is None:
                added = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
                if not isinstance(added, av.VideoStream):
                    raise ConfigError(f"{codec}: not a video codec")
                stream = added
                stream.width, stream.height = rgb.shape[1], rgb.shape[0]
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(crf), "preset": preset}
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                container.mux(packet)
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    finally:
        container.close()
