"""Hostile rasters for ``mafs tiles --from-geotiff/--from-corners/--complete``, kept as data.

Numbers: NaN, infinite and nodata pixels are nodata (the rest imports normally); a raster
with no valid pixel, a pixel type that is not imagery or a degenerate georeference is a
one-line error. Bounded work: the source's and the result's pixels are checked against
``MAFS_MAX_IMAGE_PIXELS`` before anything is read or allocated. Every refusal is one line
on stderr (C libraries' and numpy's chatter included), exit 2, and nothing written.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rasterio.transform import Affine
from rasters import (
    MERCATOR_TRANSFORM,
    gradient,
    noise,
    truncated,
    write_declared,
    write_png,
    write_raster,
)

from mafs_tools.cli.main import main
from mafs_tools.resources import ResourceLimitError

SMALL_LIMIT = "1000000"
"""MAFS_MAX_IMAGE_PIXELS of the rows marked ``limited``: 1 Mpx."""


@dataclass
class Row:
    args: list[str]
    rc: int
    needles: list[str] = field(default_factory=list)
    limited: bool = False
    check: Callable[[Path], None] | None = None
    """For rc 0: asserts on the written map directory."""


def _geotiff_args(source: Path, out: Path, *extra: str) -> list[str]:
    return ["tiles", "--from-geotiff", str(source), "--out", str(out), "--quiet", *extra]


def _image(out: Path) -> np.ndarray:
    return np.asarray(Image.open(out / "img.png"))


# ----------------------------------------------------------------------------- numbers


def one_nan_pixel_in_an_orthophoto(tmp: Path) -> Row:  # GT_onenan
    pixels = gradient()
    write_raster(tmp / "clean.tif", pixels.copy())
    pixels[:, 0, 0] = np.nan
    source = write_raster(tmp / "onenan.tif", pixels)

    def check(out: Path) -> None:
        assert main(_geotiff_args(tmp / "clean.tif", tmp / "clean")) == 0
        image, clean = _image(out).astype(int), _image(tmp / "clean").astype(int)
        assert (image > 0).mean() > 0.9 and image.max() == 255
        assert image[0, 0].max() == 0  # the NaN pixel is nodata
        # Away from the NaN pixel the map is the one without it.
        assert np.abs(image[3:, 3:] - clean[3:, 3:]).max() <= 1

    return Row(_geotiff_args(source, tmp / "map"), 0, check=check)


def half_nan_float_bands(tmp: Path) -> Row:  # GT_nanfloat
    pixels = gradient(bands=5)
    pixels[:, :, 30:] = np.nan
    source = write_raster(tmp / "nanfloat.tif", pixels)

    def check(out: Path) -> None:
        image = _image(out)
        west, east = image[:, : image.shape[1] // 2 - 2], image[:, image.shape[1] // 2 + 2 :]
        assert west.max() > 240 and west.std() > 40  # stretched over its own range
        assert east.max() == 0  # nodata

    return Row(_geotiff_args(source, tmp / "map"), 0, check=check)


def declared_nodata_pixels(tmp: Path) -> Row:
    pixels = gradient(bands=1)
    pixels[:, 20:25, :] = -9999.0
    source = write_raster(tmp / "nodata.tif", pixels, nodata=-9999.0)

    def check(out: Path) -> None:
        image = _image(out)
        assert image.max() == 255 and (image[:15] > 0).mean() > 0.9
        assert image[21:24].max() == 0

    return Row(_geotiff_args(source, tmp / "map"), 0, check=check)


def all_nan(tmp: Path) -> Row:  # GT_allnan
    source = write_raster(tmp / "allnan.tif", np.full((3, 60, 60), np.nan, np.float32))
    return Row(_geotiff_args(source, tmp / "map"), 2, ["allnan.tif", "no valid pixels"])


def all_infinite(tmp: Path) -> Row:  # GT_inf
    source = write_raster(tmp / "inf.tif", np.full((3, 60, 60), np.inf, np.float64))
    return Row(_geotiff_args(source, tmp / "map"), 2, ["inf.tif", "no valid pixels"])


def all_the_nodata_value(tmp: Path) -> Row:
    source = write_raster(tmp / "zeros.tif", np.zeros((60, 60), np.uint16), nodata=0)
    return Row(_geotiff_args(source, tmp / "map"), 2, ["no valid pixels", "0 (nodata)"])


def complex_pixels(tmp: Path) -> Row:  # GT_complex
    source = write_raster(tmp / "complex.tif", np.ones((60, 60), np.complex64))
    return Row(_geotiff_args(source, tmp / "map"), 2, ["complex64", "not imagery"])


def zero_pixel_size(tmp: Path) -> Row:  # GT_zeropx
    zero = Affine(0, 0, 733601, 0, 0, 3725139)
    source = write_raster(tmp / "zeropx.tif", noise((3, 60, 60)), transform=zero)
    return Row(_geotiff_args(source, tmp / "map"), 2, ["zeropx.tif", "degenerate"])


def truncated_geotiff(tmp: Path) -> Row:  # GT_trunc
    whole = write_raster(tmp / "whole.tif", noise((3, 300, 300)))
    source = truncated(whole, tmp / "trunc.tif")
    whole.unlink()
    return Row(_geotiff_args(source, tmp / "map"), 2, ["trunc.tif", "truncated or corrupt"])


def four_identical_corners(tmp: Path) -> Row:  # FC03
    image = write_png(tmp / "img.png", noise((100, 120, 3)))
    corners = ",".join(["60.17,24.94"] * 4)
    args = ["tiles", "--from-corners", str(image), "--corners", corners, "--out", str(tmp / "m")]
    return Row(args, 2, ["--corners", "enclose no area"])


def four_corners_on_a_line(tmp: Path) -> Row:
    image = write_png(tmp / "img.png", noise((100, 120, 3)))
    corners = "60.17,24.94,60.17,24.941,60.17,24.942,60.17,24.943"
    args = ["tiles", "--from-corners", str(image), "--corners", corners, "--out", str(tmp / "m")]
    return Row(args, 2, ["--corners", "enclose no area"])


# ----------------------------------------------------------------------------- bounded work


def declared_too_many_pixels(tmp: Path) -> Row:  # GT_huge
    source = write_declared(tmp / "huge.tif", 4000, 4000)
    return Row(_geotiff_args(source, tmp / "map"), 2, ["huge.tif", "image limit"], limited=True)


def resolution_too_fine(tmp: Path) -> Row:  # GT_res_tiny
    source = write_raster(tmp / "ortho.tif", noise((3, 60, 60)))
    args = _geotiff_args(source, tmp / "map", "--resolution", "0.01")
    return Row(args, 2, ["ortho.tif", "the map would be", "--resolution"], limited=True)


def corners_warp_too_large(tmp: Path) -> Row:  # FC09
    image = write_png(tmp / "img.png", noise((100, 120, 3)))
    args = ["tiles", "--from-corners", str(image), "--corners", "60.18,24.94,60.17,24.95",
            "--resolution", "0.5", "--out", str(tmp / "m")]  # fmt: skip
    return Row(args, 2, ["--corners", "the map would be"], limited=True)


def complete_a_truncated_img_tif(tmp: Path) -> Row:  # CM08
    whole = write_raster(tmp / "whole.tif", noise((3, 300, 300)), crs="EPSG:3857",
                         transform=MERCATOR_TRANSFORM)  # fmt: skip
    truncated(whole, (tmp / "m").mkdir() or tmp / "m" / "img.tif")
    whole.unlink()
    return Row(["tiles", "--complete", str(tmp / "m")], 2, ["img.tif", "truncated or corrupt"])


def complete_too_many_pixels(tmp: Path) -> Row:  # CM11
    write_declared(tmp / "m" / "img.tif", 2000, 2000, MERCATOR_TRANSFORM)
    return Row(["tiles", "--complete", str(tmp / "m")], 2, ["img.tif", "image limit"], limited=True)


ROWS: dict[str, Callable[[Path], Row]] = {
    f.__name__: f
    for f in (
        one_nan_pixel_in_an_orthophoto,
        half_nan_float_bands,
        declared_nodata_pixels,
        all_nan,
        all_infinite,
        all_the_nodata_value,
        complex_pixels,
        zero_pixel_size,
        truncated_geotiff,
        four_identical_corners,
        four_corners_on_a_line,
        declared_too_many_pixels,
        resolution_too_fine,
        corners_warp_too_large,
        complete_a_truncated_img_tif,
        complete_too_many_pixels,
    )
}


def _files(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::numpy.exceptions.ComplexWarning")
@pytest.mark.parametrize("name", sorted(ROWS))
def test_hostile_rasters_import_cleanly_or_are_one_line_errors(
    name: str, tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    row = ROWS[name](tmp_path)
    if row.limited:
        monkeypatch.setenv("MAFS_MAX_IMAGE_PIXELS", SMALL_LIMIT)
    inputs = _files(tmp_path)
    capfd.readouterr()
    assert main(row.args) == row.rc
    err = capfd.readouterr().err.strip()
    if row.rc:
        assert len(err.splitlines()) == 1, err
        assert err.startswith("mafs: error: "), err
        for needle in row.needles:
            assert needle in err, err
        assert _files(tmp_path) == inputs  # nothing written, nothing left behind
    else:
        assert err == ""
        assert row.check is not None
        row.check(tmp_path / "map")


def test_the_pixel_limit_is_on_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    from mafs_tools.tiles.geotiff import check_grid_pixels

    monkeypatch.delenv("MAFS_MAX_IMAGE_PIXELS", raising=False)
    check_grid_pixels(16384, 16384, "a map")  # 268 Mpx: the limit itself passes
    with pytest.raises(ResourceLimitError, match="a map: the map would be 16385x16384 px"):
        check_grid_pixels(16385, 16384, "a map")
    monkeypatch.setenv("MAFS_MAX_IMAGE_PIXELS", "1000000000")
    check_grid_pixels(30000, 30000, "a map")
