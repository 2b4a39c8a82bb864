"""Particle-cloud snapshots of a run (``particles.npz``), for ``mafs report``.

A fixed-size random subsample of the particles after each frame's update, with their
normalised weights, in WGS 84 degrees. The subsample comes from its own seeded generator,
so recording never changes the filter's trajectory.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mafs_tools.dataset.atomic import atomic_write_bytes
from mafs_tools.errors import DatasetError
from mafs_tools.masks import Mask, mask_ids

if TYPE_CHECKING:  # torch-backed types: mafs report reads snapshots without importing torch
    from localization.maps import SemanticMap
    from localization.state import Particles

MASK_SAMPLES = 4
"""How many frames' masks a run keeps for the report (``OUT/masks/``)."""


@dataclass(frozen=True)
class ParticleSnapshots:
    """``lat``, ``lon``: (F, K) float64 degrees; ``weight``: (F, K) float32, each row summing
    to the share of the filter's weight its K particles carry (NaN pads frames with fewer than
    K particles); ``frame``: (F,) file names."""

    frame: tuple[str, ...]
    lat: NDArray[np.float64]
    lon: NDArray[np.float64]
    weight: NDArray[np.float32]

    def __len__(self) -> int:
        return len(self.frame)


class ParticleRecorder:
    """Collects ``per_frame`` particles after every step: pass :meth:`record` as the
    ``on_step`` hook of :func:`localization.run.localize_route`."""

    def __init__(self, per_frame: int = 400, seed: int = 0) -> None:
        self.per_frame = per_frame
        self.rng = np.random.default_rng(seed)
        self.indices: list[int] = []
        self.col: list[NDArray[np.float64]] = []
        self.row: list[NDArray[np.float64]] = []
        self.weight: list[NDArray[np.float32]] = []

    def record(self, index: int, particles: Particles) -> None:
        """Keep a random ``per_frame`` of ``particles`` (after frame ``index``)."""
        n = len(particles)
        k = min(n, self.per_frame)
        pick = np.sort(self.rng.choice(n, size=k, replace=False))
        pad = self.per_frame - k
        weights = particles.normalised_weights().detach().cpu().numpy()[pick]
        self.indices.append(index)
        for store, values in (
            (self.col, particles.col.detach().cpu().numpy()[pick]),
            (self.row, particles.row.detach().cpu().numpy()[pick]),
        ):
            store.append(np.pad(values.astype(np.float64), (0, pad), constant_values=np.nan))
        self.weight.append(np.pad(weights.astype(np.float32), (0, pad), constant_values=np.nan))

    def snapshots(self, frames: Sequence[str], semantic_map: SemanticMap) -> ParticleSnapshots:
        """The recorded particles in degrees; ``frames``: the route's frame names."""
        if not self.indices:
            empty = np.zeros((0, self.per_frame))
            return ParticleSnapshots((), empty, empty.copy(), empty.astype(np.float32))
        lon, lat = semantic_map.georef.pixel_to_lonlat(np.stack(self.col), np.stack(self.row))
        return ParticleSnapshots(
            tuple(frames[i] for i in self.indices),
            np.asarray(lat, dtype=np.float64),
            np.asarray(lon, dtype=np.float64),
            np.stack(self.weight),
        )


def write_snapshots(path: Path, snapshots: ParticleSnapshots) -> Path:
    """Write ``particles.npz`` atomically (compressed, no pickled objects)."""
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        frame=np.array(snapshots.frame, dtype=np.str_),
        lat=snapshots.lat,
        lon=snapshots.lon,
        weight=snapshots.weight,
    )
    return atomic_write_bytes(path, buffer.getvalue())


def read_snapshots(path: Path) -> ParticleSnapshots:
    """Read ``particles.npz`` through :func:`~mafs_tools.dataset.npz.read_npz` (sizes
    checked before inflating, no pickles): ``frame`` (F,) names, ``lat`` / ``lon`` (F, K)
    degrees and ``weight`` (F, K), NaN only where a frame had fewer than K particles. A
    malformed file is a one-line :class:`DatasetError`."""
    from mafs_tools.dataset.npz import read_npz

    data = read_npz(path, ("frame", "lat", "lon", "weight"))
    frame, lat, lon, weight = (data[k] for k in ("frame", "lat", "lon", "weight"))
    if frame.ndim != 1 or frame.dtype.kind not in "US":
        raise DatasetError(f"{path}: frame must be a list of file names, got {frame.dtype}")
    if not all(a.dtype.kind in "fiu" for a in (lat, lon, weight)):
        raise DatasetError(f"{path}: lat, lon and weight must be numbers")
    if not (lat.ndim == 2 and lat.shape == lon.shape == weight.shape and len(frame) == len(lat)):
        raise DatasetError(f"{path}: frame, lat, lon and weight disagree in shape")
    lat, lon = lat.astype(np.float64), lon.astype(np.float64)
    weight = weight.astype(np.float32)
    with np.errstate(invalid="ignore"):
        bad = np.isinf(lat) | np.isinf(lon) | (np.abs(lat) > 90) | (np.abs(lon) > 180)
        bad |= np.isinf(weight) | (weight < 0)
    if bad.any():
        raise DatasetError(
            f"{path}: {int(bad.sum())} particles with coordinates off the globe or a weight "
            "that is infinite or negative"
        )
    return ParticleSnapshots(tuple(str(f) for f in frame), lat, lon, weight)


def mask_sample_indices(frames: int, count: int = MASK_SAMPLES) -> set[int]:
    """Evenly spaced frame indices whose masks a run keeps for the report."""
    return {int(i) for i in np.linspace(0, frames - 1, min(count, frames))} if frames else set()


def keeping_masks(
    masks: Callable[[int], Mask],
    frames: Sequence[str],
    out: Path,
    count: int = MASK_SAMPLES,
) -> Callable[[int], Mask]:
    """Wrap a mask source so that the masks of :func:`mask_sample_indices` frames are also
    written to ``out/<frame stem>.png`` (the model's segmentation, shown by ``mafs report``)."""
    from mafs_tools.dataset.labels import write_label_png

    keep = mask_sample_indices(len(frames), count)

    def read(index: int) -> Mask:
        mask = masks(index)
        if index in keep:
            write_label_png(out / f"{Path(frames[index]).stem}.png", mask_ids(mask))
        return mask

    return read
