from __future__ import annotations

import bz2
import json
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.classes import SemanticClass
from mafs_tools.cli.main import main
from mafs_tools.dataset import MapDir
from mafs_tools.geo import Bounds, MapGeoref, lonlat_to_mercator
from mafs_tools.osm import class_shares, rasterize, read_osm

REPO = Path(__file__).resolve().parents[2]
HELSINKI = REPO / "data" / "osm" / "Helsinki.osm.pbf"
KIASMA_WAY = 8042215


@pytest.fixture(scope="module")
def helsinki_features():
    return read_osm(HELSINKI)


def test_helsinki_class_shares_are_plausible_and_stable(helsinki_features) -> None:
    georef = MapGeoref.from_bounds_at_zoom(helsinki_features.extent, 17)
    labels = rasterize(helsinki_features, georef)
    shares = class_shares(labels)
    # A dense city centre: a third buildings, a fifth roads, parks and the harbour.
    assert 0.24 < shares["building"] < 0.36
    assert 0.15 < shares["road"] < 0.27
    assert 0.10 < shares["vegetation"] < 0.18
    assert 0.03 < shares["water"] < 0.09
    assert 0.22 < shares["ground"] < 0.38
    np.testing.assert_array_equal(labels, rasterize(read_osm(HELSINKI), georef))


def _kiasma_lonlat() -> np.ndarray:
    import osmium

    found: list[np.ndarray] = []

    class Handler(osmium.SimpleHandler):
        def way(self, w):
            if w.id == KIASMA_WAY:
                found.append(np.array([(n.lon, n.lat) for n in w.nodes]))

    Handler().apply_file(str(HELSINKI), locations=True)
    return found[0]


def test_known_building_footprint_within_one_pixel(tmp_path: Path) -> None:
    """Kiasma as rasterised by mafs vs. its OSM polygon rasterised by rasterio."""
    import cv2
    import rasterio.features
    from affine import Affine
    from shapely.geometry import Polygon

    ring = _kiasma_lonlat()
    pad = 0.0006
    bbox = Bounds(
        ring[:, 0].min() - pad,
        ring[:, 1].min() - pad,
        ring[:, 0].max() + pad,
        ring[:, 1].max() + pad,
    )
    map_dir = tmp_path / "map"
    assert (
        main(
            [
                "osm",
                str(HELSINKI),
                "--map",
                str(map_dir),
                "--bbox",
                ",".join(map(str, bbox.as_dict().values())),
            ]
        )
        == 0
    )
    mapdir = MapDir.open(map_dir)
    g = mapdir.georef
    labels = mapdir.read_labels()
    x, y = lonlat_to_mercator(ring[:, 0], ring[:, 1])
    xw, yn = lonlat_to_mercator(g.bounds.west, g.bounds.north)
    xe, ys = lonlat_to_mercator(g.bounds.east, g.bounds.south)
    transform = Affine(
        float(xe - xw) / g.width, 0.0, float(xw), 0.0, -float(yn - ys) / g.height, float(yn)
    )
    reference = rasterio.features.rasterize(
        [(Polygon(np.stack([x, y], axis=1)), 1)], out_shape=(g.height, g.width), transform=transform
    ).astype(bool)
    ours = labels == SemanticClass.BUILDING
    kernel = np.ones((3, 3), np.uint8)
    eroded = cv2.erode(reference.astype(np.uint8), kernel).astype(bool)
    dilated = cv2.dilate(reference.astype(np.uint8), kernel).astype(bool)
    assert reference.sum() > 2000  # Kiasma is ~ 4,500 m2 at 0.15 m/px
    assert ours[eroded].all(), "pixels inside the footprint are not building"
    # Building pixels connected to Kiasma stay within one pixel of its polygon.
    _, components = cv2.connectedComponents(ours.astype(np.uint8), connectivity=4)
    kiasma_ids = np.unique(components[eroded])
    kiasma = np.isin(components, kiasma_ids[kiasma_ids > 0])
    assert not (kiasma & ~dilated).any(), "building pixels more than 1 px outside the polygon"
    meta = json.loads((map_dir / "map.json").read_text())
    assert meta["attribution"] == ["© OpenStreetMap contributors (ODbL)"]
    assert (map_dir / "label_preview.png").is_file()


def _osm_xml() -> str:
    """A tiny synthetic extract around (24.94, 60.17): every rule in one file."""
    lon0, lat0, d = 24.94, 60.17, 0.0001  # d ~ 5.5 m east, 11 m north
    nodes: list[str] = []
    ways: list[str] = []

    def node(i: int, dx: float, dy: float, tags: str = "") -> int:
        lat, lon = lat0 + dy * d, lon0 + dx * d
        nodes.append(f'<node id="{i}" version="1" lat="{lat:.7f}" lon="{lon:.7f}">{tags}</node>')
        return i

    def way(i: int, refs: list[int], tags: dict[str, str]) -> None:
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        ways.append(f'<way id="{i}" version="1">{nd}{tg}</way>')

    # Park square 0..20 x 0..20 with a building ring (courtyard hole 8..12) in its centre.
    park = [node(1, 0, 0), node(2, 20, 0), node(3, 20, 20), node(4, 0, 20)]
    way(100, [*park, park[0]], {"leisure": "park"})
    outer = [node(5, 5, 5), node(6, 15, 5), node(7, 15, 15), node(8, 5, 15)]
    inner = [node(9, 8, 8), node(10, 12, 8), node(11, 12, 12), node(12, 8, 12)]
    way(101, [*outer, outer[0]], {})
    way(102, [*inner, inner[0]], {})
    relation = (
        '<relation id="500" version="1"><member type="way" ref="101" role="outer"/>'
        '<member type="way" ref="102" role="inner"/><tag k="type" v="multipolygon"/>'
        '<tag k="building" v="yes"/></relation>'
    )
    # A lake 30..40 x 0..10 with a primary road bridge across it and a tunnel under it.
    lake = [node(20, 30, 0), node(21, 40, 0), node(22, 40, 10), node(23, 30, 10)]
    way(103, [*lake, lake[0]], {"natural": "water"})
    way(104, [node(24, 28, 5), node(25, 42, 5)], {"highway": "primary", "bridge": "yes"})
    way(105, [node(26, 35, -2), node(27, 35, 12)], {"highway": "primary", "tunnel": "yes"})
    # A coastline running north along x=50: land on its left (west), sea east of it.
    way(106, [node(30, 50, -20), node(31, 50, 40)], {"natural": "coastline"})
    body = "".join(nodes) + "".join(ways) + relation
    return f'<?xml version="1.0" encoding="UTF-8"?><osm version="0.6" generator="test">{body}</osm>'


def _synthetic_labels(path: Path) -> tuple[np.ndarray, MapGeoref]:
    bounds = Bounds(24.9395, 60.1690, 24.9460, 60.1740)
    georef = MapGeoref.from_bounds_at_zoom(bounds, 20)
    return rasterize(read_osm(path), georef), georef


def _at(labels: np.ndarray, georef: MapGeoref, dx: float, dy: float) -> int:
    col, row = georef.lonlat_to_pixel(lon=24.94 + dx * 0.0001, lat=60.17 + dy * 0.0001)
    return int(labels[int(row), int(col)])


def test_synthetic_rules_holes_precedence_bridges_coast(tmp_path: Path) -> None:
    path = tmp_path / "tiny.osm"
    path.write_text(_osm_xml())
    labels, g = _synthetic_labels(path)
    assert _at(labels, g, 2, 2) == SemanticClass.VEGETATION  # park
    assert _at(labels, g, 6, 6) == SemanticClass.BUILDING  # building ring
    assert _at(labels, g, 10, 10) == SemanticClass.VEGETATION  # courtyard shows the park
    assert _at(labels, g, 32, 8) == SemanticClass.WATER  # lake
    assert _at(labels, g, 32, 5) == SemanticClass.ROAD  # bridge over the lake
    assert _at(labels, g, 35, 2) == SemanticClass.WATER  # tunnel is not drawn
    assert _at(labels, g, 55, 10) == SemanticClass.WATER  # sea east of the coastline
    assert _at(labels, g, 45, 30) == SemanticClass.GROUND  # land west of it
    # The road is 10 m wide: about 10 m / (0.075 m/px) = 133 px across.
    col, _ = g.lonlat_to_pixel(lon=24.94 + 29 * 0.0001, lat=60.17)
    column = labels[:, int(col)]
    assert abs(int((column == SemanticClass.ROAD).sum()) - 10 / g.meters_per_pixel) < 3
    compressed = tmp_path / "tiny.osm.bz2"
    compressed.write_bytes(bz2.compress(path.read_bytes()))
    np.testing.assert_array_equal(_synthetic_labels(compressed)[0], labels)


def test_bad_osm_input(tmp_path: Path, capsys) -> None:
    junk = tmp_path / "junk.osm"
    junk.write_text("this is not xml")
    assert main(["osm", str(junk), "--map", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mafs: error:") and "junk.osm" in err and "\n" not in err
    assert not (tmp_path / "m" / "label.png").exists()
    assert main(["osm", str(HELSINKI), "--map", str(tmp_path / "m"), "--bbox", "1,2,3"]) == 2
    assert "WEST,SOUTH,EAST,NORTH" in capsys.readouterr().err


def test_image_flag_renders_a_stand_in_image(tmp_path: Path) -> None:
    bbox = "24.9440,60.1690,24.9480,60.1710"
    map_dir = tmp_path / "m"
    assert (
        main(
            ["osm", str(HELSINKI), "--map", str(map_dir), "--bbox", bbox, "--zoom", "18", "--image"]
        )
        == 0
    )
    mapdir = MapDir.open(map_dir)
    rgb = mapdir.read_image()
    labels = mapdir.read_labels()
    assert rgb.shape == (*labels.shape, 3)
    # Vegetation renders greener than buildings.
    green = rgb[..., 1].astype(float) - rgb[..., 0]
    assert (
        green[labels == SemanticClass.VEGETATION].mean()
        > green[labels == SemanticClass.BUILDING].mean() + 20
    )
    assert json.loads((map_dir / "map.json").read_text())["image_source"].startswith("rendered")


@pytest.mark.parametrize(
    "bbox",
    [
        "10,10,10.01,10.01",
        "24.96,60.165,24.97,60.17",
        "24.94,60.18,24.945,60.19",
        "24.90,60.165,24.935,60.17",
    ],
    ids=["Nigeria", "east of the extract", "north of it", "west, touching its edge"],
)
def test_a_box_outside_the_extract_is_refused(tmp_path: Path, refused, bbox: str) -> None:
    """It would be a complete-looking map of nothing but ground."""
    map_dir = tmp_path / "m"
    args = ["osm", HELSINKI, "--map", map_dir, "--bbox", bbox, "--zoom", "17"]
    refused(args, [HELSINKI], "lies outside the extract", "use a box inside the extract")
    assert not map_dir.exists()
