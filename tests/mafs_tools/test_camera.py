from __future__ import annotations

import math

import pytest

from mafs_tools.camera import CAMERA_PRESETS, Camera, camera_preset
from mafs_tools.errors import InputError
from mafs_tools.geo import Bounds, MapGeoref


def test_footprint_follows_field_of_view() -> None:
    cam = Camera("square", 1000, 1000, 90.0)
    width, height = cam.footprint_m(200.0)
    assert width == pytest.approx(400.0)
    assert height == pytest.approx(400.0)
    wide = Camera("wide", 3840, 2160, 73.7)
    w, h = wide.footprint_m(200.0)
    assert w == pytest.approx(2 * 200 * math.tan(math.radians(36.85)))
    assert h == pytest.approx(w * 2160 / 3840)
    assert wide.vfov_deg < wide.hfov_deg


def test_footprint_in_map_pixels() -> None:
    georef = MapGeoref(7615, 5258, Bounds(120.3301, 30.3002, 120.3506, 30.3179))
    cam = Camera("square", 400, 400, 90.0)
    px, _ = cam.footprint_px(100.0, georef)
    assert px == pytest.approx(200.0 / georef.meters_per_pixel)


def test_presets_have_published_fields_of_view() -> None:
    assert camera_preset("mavic3e-wide").hfov_deg == pytest.approx(73.74, abs=0.01)
    assert camera_preset("phantom4").hfov_deg == pytest.approx(83.97, abs=0.01)
    assert set(CAMERA_PRESETS) >= {"mavic3e-wide", "mavic3", "mini", "phantom4"}
    with pytest.raises(InputError, match="choose one of"):
        camera_preset("nope")
