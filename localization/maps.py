"""The semantic map prepared once for the filter: working grid and distance fields.

The satellite ``label.png`` is reduced to a working grid of about ``resolution_m`` metres
per pixel (the views are compared at ~0.5-1 m per view pixel, so finer maps only cost
memory). For each class of the model, the distance (working pixels) to the nearest pixel
of that class is stored as uint8, clipped at ``clip_m``: a 7,600 x 7,600 px zoom-19 map
at 0.5 m/px costs 5 x 3,800 x 3,800 bytes = 72 MB.

Big maps: the fields are built tile by tile (:data:`FIELD_TILE_PX`, each tile with a halo
of ``clip_px + 1`` pixels, which holds every pixel that can be nearer than the clip, so
the fields equal a whole-map transform exactly), and with ``fields_path`` they live in a
memory-mapped ``.npy`` file instead of RAM: a 10 km x 10 km map at 0.5 m/px is 2 GB of
fields that the kernel pages in where the particles look. :meth:`SemanticMap.cached` keeps
them in a cache folder under a key of the labels and the settings, so a later run on the
same map maps the finished files instead of building them again, once their contents
match the digests recorded when they were built.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from mafs_tools.classes import IGNORE_INDEX, SemanticClass
from mafs_tools.dataset.atomic import atomic_npy, atomic_write_json
from mafs_tools.dataset.jsonfile import read_json_object
from mafs_tools.errors import InputError
from mafs_tools.geo import MapGeoref

_LOG = logging.getLogger(__name__)

MODEL_CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass.GROUND,
    SemanticClass.BUILDING,
    SemanticClass.ROAD,
    SemanticClass.VEGETATION,
    SemanticClass.WATER,
)
"""The satellite classes the measurement compares (UAV roof -> building, vehicle -> road)."""


def class_channel_lut() -> NDArray[np.int64]:
    """(256,) map from a satellite class id to its channel in the fields (-1: not used)."""
    lut = np.full(256, -1, dtype=np.int64)
    for channel, cls in enumerate(MODEL_CLASSES):
        lut[int(cls)] = channel
    return lut


FIELD_TILE_PX = 2048
"""Side of the tiles the distance fields are built in (working pixels): bounds the
transform's float32 temporaries to ~(tile + 2 halo)^2 x 4 bytes whatever the map size."""
_STRIP_BLOCKS = 512
"""Output rows per strip of :func:`downsample_labels` (bounds its float32 temporaries)."""


def downsample_labels(labels: NDArray[np.uint8], factor: int) -> NDArray[np.uint8]:
    """Majority class of each ``factor`` x ``factor`` block (ignore counts as ground).

    Done in strips of whole blocks, so the temporaries stay small on big maps.
    """
    import cv2

    if factor == 1:
        return labels
    height, width = labels.shape[0] // factor, labels.shape[1] // factor
    ids = np.asarray([int(c) for c in MODEL_CLASSES], dtype=np.uint8)
    out = np.empty((height, width), dtype=np.uint8)
    for top in range(0, height, _STRIP_BLOCKS):
        bottom = min(height, top + _STRIP_BLOCKS)
        strip = labels[top * factor : bottom * factor, : width * factor]
        votes = [
            cv2.resize(
                (strip == cls).astype(np.float32),
                (width, bottom - top),
                interpolation=cv2.INTER_AREA,
            )
            for cls in MODEL_CLASSES
        ]
        out[top:bottom] = ids[np.argmax(np.stack(votes), axis=0)]
    return out


def _ignore_as_ground(labels: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A uint8 copy of ``labels`` with the ignore id replaced by ground (0), in strips."""
    out = np.empty(labels.shape, dtype=np.uint8)
    step = _STRIP_BLOCKS * 8
    for top in range(0, labels.shape[0], step):
        strip = labels[top : top + step]
        out[top : top + step] = np.where(strip == IGNORE_INDEX, 0, strip)
    return out


def distance_fields(
    work: NDArray[np.uint8],
    clip_px: int,
    outside_px: int,
    out: NDArray[np.uint8] | None = None,
    tile_px: int = FIELD_TILE_PX,
) -> NDArray[np.uint8]:
    """(C, H + 2, W + 2) uint8 distance fields of the (H, W) working grid ``work``.

    Working pixels to the nearest pixel of each :data:`MODEL_CLASSES` class, rounded and
    clipped at ``clip_px``, inside a one-pixel border of ``outside_px``. Built tile by
    tile with a halo of ``clip_px + 1`` pixels: a pixel nearer than the clip lies inside
    the halo, so each value equals the whole-map transform's. ``out``: where to write
    (e.g. a memory-mapped array of that shape), else a new array.
    """
    import cv2

    height, width = work.shape
    shape = (len(MODEL_CLASSES), height + 2, width + 2)
    if out is None:
        out = np.empty(shape, dtype=np.uint8)
    elif out.shape != shape or out.dtype != np.uint8:
        raise ValueError(f"fields buffer is {out.shape} {out.dtype}, need {shape} uint8")
    out[:, 0, :] = outside_px
    out[:, -1, :] = outside_px
    out[:, :, 0] = outside_px
    out[:, :, -1] = outside_px
    halo = clip_px + 1
    for top in range(0, height, tile_px):
        bottom = min(height, top + tile_px)
        up, down = max(0, top - halo), min(height, bottom + halo)
        for left in range(0, width, tile_px):
            right = min(width, left + tile_px)
            west, east = max(0, left - halo), min(width, right + halo)
            window = work[up:down, west:east]
            for channel, klass in enumerate(MODEL_CLASSES):
                target = out[channel, 1 + top : 1 + bottom, 1 + left : 1 + right]
                absent = window != klass
                if absent.all():
                    target[...] = clip_px  # nothing of the class within the clip
                    continue
                distance = cv2.distanceTransform(
                    absent.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
                )
                inner = distance[top - up : bottom - up, left - west : right - west]
                target[...] = np.minimum(np.round(inner), clip_px).astype(np.uint8)
    return out


def _digest(array: NDArray[np.uint8]) -> str:
    """BLAKE2b hex digest of the bytes of ``array`` (read in ~64 MB slices)."""
    digest = hashlib.blake2b(digest_size=16)
    flat = array.reshape(-1)
    step = 64 << 20
    for start in range(0, flat.size, step):
        digest.update(np.ascontiguousarray(flat[start : start + step]).data)
    return digest.hexdigest()


def _write_npy(path: Path, array: NDArray[np.uint8]) -> str:
    """``array`` written atomically to the ``.npy`` file ``path``; returns its digest."""
    with atomic_npy(path, array.shape) as buffer:
        buffer[...] = array
        return _digest(buffer)


def _map_npy(
    path: Path, shape: tuple[int, ...], mode: Literal["r", "c"]
) -> NDArray[np.uint8] | None:
    """The uint8 ``.npy`` file ``path`` memory-mapped, or None when it is not there, is a
    symlink (never followed: a cache entry is a file this code wrote), or is not a uint8
    array of ``shape`` and of that size (not ours, damaged or cut short)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as handle:
        try:
            version = np.lib.format.read_magic(handle)
            if version == (1, 0):
                found, fortran, dtype = np.lib.format.read_array_header_1_0(handle)
            else:
                found, fortran, dtype = np.lib.format.read_array_header_2_0(handle)
        except (OSError, ValueError):
            return None
        offset = handle.tell()
        size = os.fstat(fd).st_size
        if found != shape or fortran or dtype != np.uint8 or size != offset + math.prod(shape):
            return None
        return np.memmap(handle, dtype=np.uint8, mode=mode, offset=offset, shape=shape)


FIELDS_CACHE_VERSION = 2
"""Part of every cache key: raise it when the fields' arithmetic or layout changes."""


def fields_cache_key(
    labels: NDArray[np.uint8],
    georef: MapGeoref,
    resolution_m: float,
    clip_m: float,
    outside_penalty: float,
) -> str:
    """Hex key of the fields that :meth:`SemanticMap.build` makes of these inputs: a
    BLAKE2b digest of the label bytes, their shape, the georeference and the settings."""
    digest = hashlib.blake2b(digest_size=16)
    b = georef.bounds
    settings: tuple[object, ...] = (
        FIELDS_CACHE_VERSION,
        labels.shape,
        georef.width,
        georef.height,
        (b.west, b.south, b.east, b.north),
        georef.crs,
        resolution_m,
        clip_m,
        outside_penalty,
    )
    digest.update(repr(settings).encode())
    rows = max(1, (64 << 20) // max(1, labels.shape[1]))  # ~64 MB at a time
    for top in range(0, labels.shape[0], rows):
        digest.update(np.ascontiguousarray(labels[top : top + rows]).data)
    return digest.hexdigest()


def _working_grid(georef: MapGeoref, factor: int) -> MapGeoref:
    """The georeference of the working grid: ``factor`` x ``factor`` blocks of ``georef``;
    the cropped remainder rows/columns shrink the bounds to whole blocks."""
    width, height = georef.width // factor, georef.height // factor
    if factor == 1:
        return georef.with_size(width, height)
    from mafs_tools.geo import Bounds

    west, north = georef.pixel_to_lonlat(0, 0)
    east, south = georef.pixel_to_lonlat(width * factor, height * factor)
    return MapGeoref(
        width, height, Bounds(float(west), float(south), float(east), float(north)), georef.crs
    )


def _factor(georef: MapGeoref, resolution_m: float) -> int:
    """Map pixels per working pixel along each axis."""
    return max(1, round(resolution_m / georef.meters_per_pixel))


def _clip_px(grid: MapGeoref, clip_m: float, outside_penalty: float) -> tuple[int, int]:
    """The fields' clip and off-map cost in working pixels."""
    clip_px = int(min(255, max(2, round(clip_m / grid.meters_per_pixel))))
    return clip_px, int(min(255, round(clip_px * outside_penalty)))


@dataclass(frozen=True)
class FieldsCacheEntry:
    """The files of one set of memory-mapped fields: ``fields`` (``<stem>.npy``, the
    (C, H + 2, W + 2) uint8 fields), ``labels`` (``<stem>.labels.npy``, the (H, W) uint8
    working grid) and ``index`` (``<stem>.json``, written last: the shapes and the
    BLAKE2b digest of each array's bytes). Every file is written to a fresh temporary
    file and renamed into place, never through a name that already exists."""

    fields: Path
    labels: Path
    index: Path

    @classmethod
    def at(cls, fields: Path) -> FieldsCacheEntry:
        return cls(
            fields,
            fields.with_name(f"{fields.stem}.labels.npy"),
            fields.with_name(f"{fields.stem}.json"),
        )

    def write(self, work: NDArray[np.uint8], clip_px: int, outside_px: int) -> dict[str, str]:
        """Build the fields of ``work`` into the entry's files; returns the digests
        (``fields``, ``labels``) that the index records."""
        height, width = work.shape
        with atomic_npy(self.fields, (len(MODEL_CLASSES), height + 2, width + 2)) as buffer:
            distance_fields(work, clip_px, outside_px, out=buffer)
            digests = {"fields": _digest(buffer)}
        digests["labels"] = _write_npy(self.labels, work)
        atomic_write_json(self.index, {"version": FIELDS_CACHE_VERSION, **digests})
        return digests

    def open(
        self, shape: tuple[int, ...], digests: dict[str, str]
    ) -> tuple[torch.Tensor, NDArray[np.uint8]]:
        """The fields (a copy-on-write map: torch wants a writable array, nothing writes
        to it) and the working labels, mapped and checked against ``digests``; an
        :class:`InputError` when they do not match (a file changed under the run)."""
        found = self._mapped(shape, digests)
        if found is None:
            raise InputError(f"{self.fields}: changed while it was being written; run again")
        return found

    def verified(self, shape: tuple[int, ...]) -> tuple[torch.Tensor, NDArray[np.uint8]] | None:
        """:meth:`open` for a cache hit: None when the entry is absent, incomplete or does
        not match its digests (damaged or tampered with: logged, then rebuilt)."""
        if not self.index.is_file():
            return None
        try:
            index = read_json_object(self.index, "fields cache index")
        except InputError:
            index = {}
        digests = {name: index.get(name) for name in ("fields", "labels")}
        valid = index.get("version") == FIELDS_CACHE_VERSION
        found = self._mapped(shape, digests) if valid else None  # type: ignore[arg-type]
        if found is None:
            _LOG.warning(
                "%s: cached distance fields do not match their checksum (damaged or "
                "changed); building them again",
                self.fields,
            )
        return found

    def _mapped(
        self, shape: tuple[int, ...], digests: dict[str, str]
    ) -> tuple[torch.Tensor, NDArray[np.uint8]] | None:
        fields = _map_npy(self.fields, shape, "c")
        labels = _map_npy(self.labels, (shape[1] - 2, shape[2] - 2), "r")
        if fields is None or labels is None:
            return None
        if _digest(fields) != digests["fields"] or _digest(labels) != digests["labels"]:
            return None
        return torch.from_numpy(fields), labels


@dataclass(frozen=True)
class SemanticMap:
    """Distance fields of a semantic map on its working grid.

    ``fields``: (C, H + 2, W + 2) uint8 tensor, working pixels to the nearest pixel of each
    :data:`MODEL_CLASSES` class, clipped at ``clip_px``, with a one-pixel border holding
    the cost of a point off the map (``outside_px``); pixel (i, j) of the map is
    ``fields[:, j + 1, i + 1]``. ``labels``: (H, W) uint8 class ids of the working grid
    (numpy, for initialisation); ``georef``: the working grid.
    """

    fields: torch.Tensor
    labels: NDArray[np.uint8]
    georef: MapGeoref
    factor: int
    clip_px: int
    outside_px: int

    @classmethod
    def build(
        cls,
        labels: NDArray[np.uint8],
        georef: MapGeoref,
        resolution_m: float = 0.5,
        clip_m: float = 25.0,
        device: str | torch.device = "cpu",
        outside_penalty: float = 1.5,
        fields_path: Path | None = None,
    ) -> SemanticMap:
        """Prepare ``labels`` (satellite class ids on ``georef``'s grid).

        ``outside_penalty``: a view point off the map costs this many times ``clip_m``.
        ``fields_path``: write the fields to this ``.npy`` file (atomically, its blocks
        allocated first: a full disk is an :class:`OutputError`) and keep them
        memory-mapped from it (CPU only), the working-grid labels likewise beside it
        (``<stem>.labels.npy``) and their digests in ``<stem>.json``
        (:class:`FieldsCacheEntry`): big maps then need RAM only for what is read.
        """
        if labels.shape != (georef.height, georef.width):
            raise InputError(
                f"label map is {labels.shape[1]}x{labels.shape[0]}, georeference says "
                f"{georef.width}x{georef.height}"
            )
        factor = _factor(georef, resolution_m)
        work = downsample_labels(_ignore_as_ground(labels), factor)
        grid = _working_grid(georef, factor)
        clip_px, outside_px = _clip_px(grid, clip_m, outside_penalty)
        height, width = work.shape
        shape = (len(MODEL_CLASSES), height + 2, width + 2)
        if fields_path is None:
            fields = distance_fields(work, clip_px, outside_px)
            tensor = torch.from_numpy(fields).to(device)
        else:
            if torch.device(device).type != "cpu":
                raise InputError(f"{fields_path}: memory-mapped fields are for CPU maps only")
            entry = FieldsCacheEntry.at(fields_path)
            stored = entry.write(work, clip_px, outside_px)
            tensor, work = entry.open(shape, stored)
        return cls(tensor, work, grid, factor, clip_px, outside_px)

    @classmethod
    def cached(
        cls,
        cache_dir: Path,
        labels: NDArray[np.uint8],
        georef: MapGeoref,
        resolution_m: float = 0.5,
        clip_m: float = 25.0,
        outside_penalty: float = 1.5,
    ) -> SemanticMap:
        """:meth:`build` with memory-mapped fields kept in ``cache_dir`` (CPU): the entry
        ``fields-<key>`` (key: :func:`fields_cache_key`; files: :class:`FieldsCacheEntry`)
        is mapped when its files match the digests of its index, else built again and
        replaced by rename (a damaged or tampered entry is never used, a planted symlink
        never written through). The same values either way."""
        if labels.shape != (georef.height, georef.width):
            raise InputError(
                f"label map is {labels.shape[1]}x{labels.shape[0]}, georeference says "
                f"{georef.width}x{georef.height}"
            )
        key = fields_cache_key(labels, georef, resolution_m, clip_m, outside_penalty)
        entry = FieldsCacheEntry.at(Path(cache_dir) / f"fields-{key}.npy")
        factor = _factor(georef, resolution_m)
        grid = _working_grid(georef, factor)
        shape = (len(MODEL_CLASSES), grid.height + 2, grid.width + 2)
        found = entry.verified(shape)
        if found is None:
            return cls.build(
                labels, georef, resolution_m, clip_m, "cpu", outside_penalty, entry.fields
            )
        clip_px, outside_px = _clip_px(grid, clip_m, outside_penalty)
        return cls(found[0], found[1], grid, factor, clip_px, outside_px)

    @classmethod
    def imagery_only(
        cls, georef: MapGeoref, resolution_m: float = 0.5, device: str | torch.device = "cpu"
    ) -> SemanticMap:
        """The working grid of a map without a semantic ``label.png``, for the RGB methods,
        which compare imagery and never read the fields: no class anywhere (every field
        at its clip), labels all ignore. Both are broadcast views: no memory."""
        factor = _factor(georef, resolution_m)
        grid = _working_grid(georef, factor)
        clip_px, outside_px = _clip_px(grid, 25.0, 1.5)
        fields = torch.full((1, 1, 1), clip_px, dtype=torch.uint8, device=device)
        shape = (len(MODEL_CLASSES), grid.height + 2, grid.width + 2)
        labels = np.broadcast_to(np.uint8(IGNORE_INDEX), (grid.height, grid.width))
        return cls(fields.expand(*shape), labels, grid, factor, clip_px, outside_px)

    @property
    def interior(self) -> torch.Tensor:
        """(C, H, W) view of the fields without the border."""
        return self.fields[:, 1:-1, 1:-1]

    @property
    def meters_per_pixel(self) -> float:
        return self.georef.meters_per_pixel

    @property
    def nbytes(self) -> int:
        return int(self.fields.numel() * self.fields.element_size() + self.labels.nbytes)

    def to(self, device: str | torch.device) -> SemanticMap:
        return SemanticMap(
            self.fields.to(device),
            self.labels,
            self.georef,
            self.factor,
            self.clip_px,
            self.outside_px,
        )
