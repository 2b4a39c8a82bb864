"""Streaming mosaic of XYZ tiles into a map GeoTIFF, cropped exactly to the map grid.

Tiles are decoded one row of tiles at a time and written into the GeoTIFF in bands of
whole 256-px blocks, so the peak memory is one row of tiles plus one band of the output,
whatever the size of the map.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mafs_tools.errors import InputError, TileError
from mafs_tools.geo import (
    ORIGIN_SHIFT_M,
    TILE_SIZE_PX,
    MapGeoref,
    Tile,
    lonlat_to_mercator,
    mercator_resolution,
)
from mafs_tools.tiles.geotiff import BLOCK_PX, open_geotiff_writer
from mafs_tools.tiles.tileimage import decode_tile

if TYPE_CHECKING:
    from rasterio.io import DatasetWriter

TileReader = Callable[[Tile], "bytes | None"]
"""A tile's bytes, ``None`` when the source has none; a TileError when it cannot be used."""

DEFAULT_MAX_TILES = 16_384
"""Default cap on the tiles of one map: 16,384 tiles of 256 px are 1.07 gigapixels, 3.2 GB of
RGB (a 33 x 33 km map at zoom 19)."""


@dataclass(frozen=True)
class MosaicPlan:
    """Which tiles a map grid needs and where its top-left pixel sits in the pyramid."""

    georef: MapGeoref
    zoom: int
    col0: int
    """Pyramid pixel column of the map's left edge (0 at the antimeridian)."""
    row0: int
    """Pyramid pixel row of the map's top edge (0 at the north edge of Web Mercator)."""

    @classmethod
    def for_georef(cls, georef: MapGeoref) -> MosaicPlan:
        if georef.zoom is None or georef.crs != "EPSG:3857":
            raise InputError("a tile mosaic needs an EPSG:3857 map grid with a zoom level")
        res = mercator_resolution(georef.zoom)
        x, y = lonlat_to_mercator(georef.bounds.west, georef.bounds.north)
        col0 = (float(x) + ORIGIN_SHIFT_M) / res
        row0 = (ORIGIN_SHIFT_M - float(y)) / res
        if abs(col0 - round(col0)) > 1e-3 or abs(row0 - round(row0)) > 1e-3:
            raise InputError("the map grid is not aligned with the tile pyramid's pixels")
        return cls(georef, georef.zoom, round(col0), round(row0))

    @property
    def tile_rows(self) -> range:
        return range(
            self.row0 // TILE_SIZE_PX,
            (self.row0 + self.georef.height - 1) // TILE_SIZE_PX + 1,
        )

    @property
    def tile_cols(self) -> range:
        return range(
            self.col0 // TILE_SIZE_PX,
            (self.col0 + self.georef.width - 1) // TILE_SIZE_PX + 1,
        )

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
    cols = plan.tile_cols
    strip = np.empty((TILE_SIZE_PX, len(cols) * TILE_SIZE_PX, 3), dtype=np.uint8)
    left = plan.col0 - cols.start * TILE_SIZE_PX

    def load(tile: Tile) -> tuple[Tile, NDArray[np.uint8] | None, str]:
        try:
            data = read(tile)
            if data is None:
                return tile, None, "not in the source"
            return tile, decode_tile(data), ""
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
                offset = (tile.x - cols.start) * TILE_SIZE_PX
                target = strip[:, offset : offset + TILE_SIZE_PX]
                if pixels is None:
                    target[:] = fill
                    result.missing[tile] = why
                else:
                    target[:] = pixels
                result.tiles += 1
            bar.update(len(row_tiles))
            top = max(plan.row0 - y * TILE_SIZE_PX, 0)
            bottom = min(plan.row0 + g.height - y * TILE_SIZE_PX, TILE_SIZE_PX)
            writer.write(strip[top:bottom, left : left + g.width])
        writer.flush()
    bar.close()
    return result
