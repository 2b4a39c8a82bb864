from __future__ import annotations

from pathlib import Path

import pytest

from mafs_tools.dataset import MapInfo, write_map_dir
from mafs_tools.geo import MapGeoref
from mafs_tools.osm import OSM_ATTRIBUTION, rasterize, read_osm

REPO = Path(__file__).resolve().parents[3]
HELSINKI = REPO / "data" / "osm" / "Helsinki.osm.pbf"


@pytest.fixture(scope="session")
def helsinki_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled Helsinki extract as a zoom-17 semantic map (0.59 m/px, 1.7k x 2.8k px)."""
    features = read_osm(HELSINKI)
    georef = MapGeoref.from_bounds_at_zoom(features.extent, 17)
    path = tmp_path_factory.mktemp("helsinki") / "map"
    write_map_dir(
        path, MapInfo(georef, attribution=(OSM_ATTRIBUTION,)), labels=rasterize(features, georef)
    )
    return path
