"""Streaming mosaic of XYZ tiles into a map GeoTIFF, cropped exactly to the map grid.

Tiles (256 px, or 512 and more at their native resolution) are decoded one row of tiles at
a time and written into the GeoTIFF in bands of whole 256-px blocks, so the peak memory is
one row of tiles plus one band of the output, whatever the size of the map.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import InputError, TileError
from mafs_tools.geo import (
    ORIGIN_SHIFT_M,
    TILE_SIZE_PX,
    Bounds,
    MapGeoref,
    Tile,
    lonlat_to_mercator,
    mercator_resolution,
)
from mafs_tools.tiles.geotiff import BLOCK_PX, open_geotiff_writer
from mafs_tools.tiles.tileimage import decode_tile, probe_tile

if TYPE_CHECKING:
    from rasterio.io import DatasetWriter

TileReader = Callable[[Tile], "bytes | None"]
"""A tile's bytes, ``None`` when the source has none; a TileError when it cannot be used."""


def _levels_above_256(tile_px: int) -> int:
    """k of a tile of 256 * 2**k pixels (k >= 0), else an InputError."""
    levels = tile_px.bit_length() - TILE_SIZE_PX.bit_length()
    if levels < 0 or tile_px != TILE_SIZE_PX << levels:
        raise InputError(f"a tile size must be 256 times a power of two, got {tile_px} px")
    return levels


DEFAULT_MAX_TILES = 16_384
"""Default cap on the tiles of one map: 16,384 tiles of 256 px are 1.07 gigapixels, 3.2 GB of
RGB (a 33 x 33 km map at zoom 19)."""


@dataclass(frozen=True)
class MosaicPlan:
    """Which tiles a map grid needs and where its top-left pixel sits in the pyramid.

    Tiles of ``tile_px`` = 256 * 2**k pixels at ``zoom`` are stitched at their native
    resolution: the map grid is that of the 256-px pyramid at ``zoom + k`` (its
    ``georef.zoom``), so a 512-px tile at zoom 18 gives the pixels of zoom 19.
    """

    georef: MapGeoref
    zoom: int
    """Zoom level of the tiles."""
    col0: int
    """Pyramid pixel column of the map's left edge (0 at the antimeridian)."""
    row0: int
    """Pyramid pixel row of the map's top edge (0 at the north edge of Web Mercator)."""
    tile_px: int = TILE_SIZE_PX
    """Width (and height) of a tile in pixels."""

    @classmethod
    def for_georef(cls, georef: MapGeoref, tile_px: int = TILE_SIZE_PX) -> MosaicPlan:
        """The plan of an EPSG:3857 grid aligned to the pixels of its zoom, from tiles of
        ``tile_px`` pixels (256 * 2**k)."""
        if georef.zoom is None or georef.crs != "EPSG:3857":
            raise InputError("a tile mosaic needs an EPSG:3857 map grid with a zoom level")
        levels = _levels_above_256(tile_px)
        if georef.zoom < levels:
            raise InputError(f"tiles of {tile_px} px need a map grid at zoom {levels} or more")
        res = mercator_resolution(georef.zoom)
        x, y = lonlat_to_mercator(georef.bounds.west, georef.bounds.north)
        col0 = (float(x) + ORIGIN_SHIFT_M) / res
        row0 = (ORIGIN_SHIFT_M - float(y)) / res
        if abs(col0 - round(col0)) > 1e-3 or abs(row0 - round(row0)) > 1e-3:
            raise InputError("the map grid is not aligned with the tile pyramid's pixels")
        return cls(georef, georef.zoom - levels, round(col0), round(row0), tile_px)

    @classmethod
    def for_box(cls, bounds: Bounds, zoom: int, tile_px: int = TILE_SIZE_PX) -> MosaicPlan:
        """The plan of the smallest pixel-aligned grid covering ``bounds`` from the tiles of
        ``zoom``, each ``tile_px`` pixels. Which tiles it needs does not depend on
        ``tile_px``; only the pixels of the grid do."""
        grid = MapGeoref.from_bounds_at_zoom(bounds, zoom + _levels_above_256(tile_px))
        return cls.for_georef(grid, tile_px)

    @property
    def tile_rows(self) -> range:
        size = self.tile_px
        return range(self.row0 // size, (self.row0 + self.georef.height - 1) // size + 1)

    @property
    def tile_cols(self) -> range:
        size = self.tile_px
        return range(self.col0 // size, (self.col0 + self.georef.width - 1) // size + 1)

    @property
    def tile_count(self) -> int:
        """How many tiles the map needs (counted, not listed)."""
        return len(self.tile_rows) * len(self.tile_cols)

    @property
    def tiles(self) -> list[Tile]:
        """Every tile the map needs, row by row from the north-west."""
        return [Tile(x, y, self.zoom) for y in self.tile_rows for x in self.tile_cols]

    def check_size(self, max_tiles: int) -> MosaicPlan:
        """``self`` if the map needs at most ``max_tiles`` tiles, else an InputError saying
        how large it would be (before any tile is listed)."""
        if self.tile_count > max_tiles:
            g = self.georef
            gigabytes = g.width * g.height * 3 / 1e9
            raise InputError(
                f"the box at zoom {self.zoom} needs {self.tile_count:,} tiles (a {g.width:,} x "
                f"{g.height:,} px map, {gigabytes:,.1f} GB of RGB), over --max-tiles "
                f"{max_tiles:,}; choose a smaller box or zoom, or raise --max-tiles"
            )
        return self


@dataclass
class StitchResult:
    tiles: int = 0
    missing: dict[Tile, str] = field(default_factory=dict)


class _BandWriter:
    """Collects rows of the output and writes them in whole-block bands."""

    def __init__(self, dataset: DatasetWriter, width: int, bands: int) -> None:
        self.dataset = dataset
        self.buffer = np.empty((BLOCK_PX, width, bands), dtype=np.uint8)
        self.filled = 0
        self.row = 0

    def write(self, rows: NDArray[np.uint8]) -> None:
        start = 0
        while start < rows.shape[0]:
            take = min(BLOCK_PX - self.filled, rows.shape[0] - start)
            self.buffer[self.filled : self.filled + take] = rows[start : start + take]
            self.filled += take
            start += take
            if self.filled == BLOCK_PX:
                self.flush()

    def flush(self) -> None:
        from rasterio.windows import Window

        if self.filled == 0:
            return
        band = self.buffer[: self.filled]
        window = Window(0, self.row, band.shape[1], self.filled)
        self.dataset.write(np.moveaxis(band, 2, 0), window=window)
        self.row += self.filled
        self.filled = 0


def stitch_to_geotiff(
    plan: MosaicPlan,
    read: TileReader,
    path: str | os.PathLike[str],
    *,
    fill: tuple[int, int, int] = (0, 0, 0),
    cog: bool = False,
    workers: int = 4,
    progress: bool = True,
) -> StitchResult:
    """Mosaic the tiles of ``plan`` (bytes from ``read``) into an RGB GeoTIFF at ``path``.

    A tile that ``read`` does not have, or that does not decode, is painted ``fill`` and
    listed in the result's ``missing``; the caller decides whether that is an error.
    """
    from tqdm import tqdm

    g = plan.georef
    result = StitchResult()
    cols, size = plan.tile_cols, plan.tile_px
    strip = np.empty((size, len(cols) * size, 3), dtype=np.uint8)
    left = plan.col0 - cols.start * size

    def load(tile: Tile) -> tuple[Tile, NDArray[np.uint8] | None, str]:
        try:
            data = read(tile)
            if data is None:
                return tile, None, "not in the source"
            return tile, decode_tile(data, (size,)), ""
        except TileError as exc:
            return tile, None, str(exc)

    bar = tqdm(
        total=len(plan.tile_rows) * len(cols), desc="stitch", unit="tile", disable=not progress
    )
    with (
        open_geotiff_writer(path, g, 3, "uint8", cog) as dataset,
        ThreadPoolExecutor(max(1, workers), thread_name_prefix="stitch") as pool,
    ):
        writer = _BandWriter(dataset, g.width, 3)
        for y in plan.tile_rows:
            row_tiles = [Tile(x, y, plan.zoom) for x in cols]
            for tile, pixels, why in pool.map(load, row_tiles):
                offset = (tile.x - cols.start) * size
                target = strip[:, offset : offset + size]
                if pixels is None:
                    target[:] = fill
                    result.missing[tile] = why
                else:
                    target[:] = pixels
                result.tiles += 1
            bar.update(len(row_tiles))
            top = max(plan.row0 - y * size, 0)
            bottom = min(plan.row0 + g.height - y * size, size)
            writer.write(strip[top:bottom, left : left + g.width])
        writer.flush()
    bar.close()
    return result


def detect_tile_size(read: TileReader, tiles: Sequence[Tile], sizes: tuple[int, ...]) -> int | None:
    """The pixel size of the first of ``tiles`` that ``read`` has as an image of one of
    ``sizes`` (its header only is read), or ``None`` when none is."""
    for tile in tiles:
        try:
            data = read(tile)
            if data is not None:
                return probe_tile(data, sizes).width
        except TileError:
            continue
    return None
