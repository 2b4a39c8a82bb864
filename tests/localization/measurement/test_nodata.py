"""No data on an imagery map (outside an orthophoto's footprint) never matches a frame.

On the real Seneca crop (tests/data/seneca) with part of it blanked as no data, and on
the coverage an imported map's ``img.png`` carries (black = no data)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from localization.measurement.features import PATCH_PX, FeatureMap
from localization.measurement.intensity import GrayMap, hist_costs, mi_costs, ncc_costs
from localization.observation import observation_from_gray
from localization.state import Particles
from mafs_tools.camera import Camera
from mafs_tools.cli.main import main
from mafs_tools.dataset import MapDir

DATA = Path(__file__).resolve().parents[2] / "data" / "seneca"
CAMERA = Camera("Canon PowerShot ELPH 300 HS", 400, 300, 71.557)


@pytest.fixture(scope="module")
def seneca_map(tmp_path_factory: pytest.TempPathFactory) -> MapDir:
    out = tmp_path_factory.mktemp("nodata") / "map"
    assert main(["tiles", "--from-geotiff", str(DATA / "map_crop.tif"), "--out", str(out)]) == 0
    return MapDir.open(out)


def _pose(georef, col: float, row: float, n: int = 1, yaw: float = 45.0) -> Particles:
    z = torch.zeros(n)
    return Particles(z + col, z + row, z + 62.0, z + yaw, z)


def test_black_is_no_data_and_a_black_speck_is_not(tmp_path: Path) -> None:
    rgb = np.full((40, 60, 3), 120, np.uint8)
    rgb[:, 40:] = 0  # outside the footprint
    rgb[10, 10] = 0  # one black pixel inside the imagery
    folder = tmp_path / "map"
    folder.mkdir()
    Image.fromarray(rgb).save(folder / "img.png")
    (folder / "detail.txt").write_text(
        "longitude_min 22.0\nlongitude_max 22.001\nlatitude_min 60.0\nlatitude_max 60.0005\n"
    )
    image, covered = MapDir.open(folder).read_image_and_coverage()
    assert image.shape == (40, 60, 3)
    assert covered[:, :40].all() and not covered[:, 40:].any()
    rgba = np.dstack([rgb, np.full((40, 60), 255, np.uint8)])
    rgba[:5, :5, 3] = 0
    Image.fromarray(rgba).save(folder / "img.png")
    _, covered = MapDir.open(folder).read_image_and_coverage()
    assert not covered[:5, :5].any() and covered[:, 40:].all()  # alpha decides, not black


def test_views_on_no_data_never_match(seneca_map: MapDir) -> None:
    rgb, covered = seneca_map.read_image_and_coverage()
    g = seneca_map.georef
    half = g.width // 2
    rgb, covered = rgb.copy(), covered.copy()
    rgb[:, half:] = 0  # the east half becomes no data
    covered[:, half:] = False
    mpp = g.meters_per_pixel
    masked = GrayMap.from_rgb(rgb, 1, mpp, 1.2, covered=covered)
    unmasked = GrayMap.from_rgb(rgb, 1, mpp, 1.2)
    frame = np.asarray(Image.open(DATA / "images" / "IMG_0474.jpg").convert("L"))
    # A frame showing an edge (a road side): the edge of the imagery fits it perfectly
    # when no data is taken for dark ground.
    edge = np.full((300, 400), 40, np.uint8)
    edge[:, :200] = 200
    views = {"photo": frame, "edge": edge}
    cols = torch.arange(half - 60, half + 60, 2.0)
    particles = Particles(
        cols, torch.full_like(cols, g.height / 2), torch.full_like(cols, 62.0),
        torch.zeros_like(cols), torch.zeros_like(cols),
    )  # fmt: skip
    for name, view in views.items():
        obs = observation_from_gray(view, CAMERA, 1024)
        for model in (ncc_costs, hist_costs, mi_costs):
            inside_only = model(particles, obs, masked)
            far = _pose(g, g.width - 5, g.height / 2)
            empty = float(model(far, obs, masked)[0])
            best = float(inside_only.min())
            if model is mi_costs:
                assert empty == pytest.approx(math.log(16))  # no imagery: no information
            else:
                assert empty == pytest.approx(1.0)
            assert best > 0.0
        if name == "edge":
            fooled = float(ncc_costs(particles, obs, unmasked).min())
            honest = float(ncc_costs(particles, obs, masked).min())
            assert fooled < 0.3 < honest  # the edge of the imagery is no road


def test_orb_takes_no_keypoint_at_the_edge_of_the_imagery(seneca_map: MapDir) -> None:
    rgb, covered = seneca_map.read_image_and_coverage()
    rgb, covered = rgb.copy(), covered.copy()
    half = rgb.shape[1] // 2
    rgb[:, half:] = 0
    covered[:, half:] = False
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    everywhere = FeatureMap.from_gray(gray)
    assert (everywhere.points[:, 0] > half - PATCH_PX / 2).sum() > 10  # the edge is a corner
    features = FeatureMap.from_gray(gray, covered=covered)
    assert len(features.points) > 100
    assert features.points[:, 0].max() < half - PATCH_PX // 2
