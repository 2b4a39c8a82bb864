"""Small real GeoTIFFs and images for the map-building tests, written by rasterio and Pillow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
from PIL import Image
from rasterio.transform import Affine

UTM_CRS = "EPSG:32616"
UTM_TRANSFORM = Affine(0.5, 0, 733601, 0, -0.5, 3725139)
"""0.5 m pixels in UTM 16N (Alabama), north-up."""
MERCATOR_TRANSFORM = Affine(1, 0, 2776000, 0, -1, 8438000)
"""1 m pixels in EPSG:3857 (Helsinki), north-up."""


def write_raster(
    path: Path,
    pixels: np.ndarray,
    *,
    crs: str | None = UTM_CRS,
    transform: Affine = UTM_TRANSFORM,
    nodata: float | None = None,
) -> Path:
    """Write (C, H, W) or (H, W) ``pixels`` as a GeoTIFF; returns ``path``."""
    bands = pixels[None] if pixels.ndim == 2 else pixels
    path.parent.mkdir(parents=True, exist_ok=True)
    profile = {
        "driver": "GTiff", "width": bands.shape[2], "height": bands.shape[1],
        "count": bands.shape[0], "dtype": bands.dtype, "crs": crs, "transform": transform,
        "nodata": nodata,
    }  # fmt: skip
    with rasterio.open(path, "w", **profile) as dataset:
        dataset.write(bands)
    return path


def write_declared(path: Path, width: int, height: int, transform: Affine = UTM_TRANSFORM) -> Path:
    """A sparse tiled RGB GeoTIFF that declares ``width`` x ``height`` px but stores no
    block (a few hundred KB on disk, gigabytes once read)."""
    crs = "EPSG:3857" if transform == MERCATOR_TRANSFORM else UTM_CRS
    profile = {
        "driver": "GTiff", "width": width, "height": height, "count": 3, "dtype": "uint8",
        "crs": crs, "transform": transform, "tiled": True, "blockxsize": 256,
        "blockysize": 256, "compress": "deflate", "sparse_ok": True,
    }  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", **profile):
        pass
    return path


def noise(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """Random uint8 pixels (incompressible)."""
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def gradient(bands: int = 3, size: int = 60) -> np.ndarray:
    """(bands, size, size) float32 ramp 0..1000 from west to east, as an orthophoto."""
    ramp = np.linspace(0, 1000, size, dtype=np.float32)
    return np.tile(ramp, (bands, size, 1))


def truncated(source: Path, path: Path) -> Path:
    """The first third of the bytes of ``source``."""
    data = source.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return path


def write_png(path: Path, pixels: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels).save(path)
    return path
