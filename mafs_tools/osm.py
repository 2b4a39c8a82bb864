"""OpenStreetMap -> semantic raster on a map's pixel grid (``mafs osm``).

Features are read once with pyosmium into plain lon/lat arrays (:class:`OsmFeatures`),
then rasterised onto any :class:`~mafs_tools.geo.MapGeoref` with OpenCV at 1/16-pixel
precision. Each class is drawn into its own layer (outer rings filled, holes cleared), and
layers are stacked by :data:`PRECEDENCE`, so a hole in a park shows whatever lies beneath
it rather than punching through to ground.

Class rules (``mafs-sat`` ids):

* building (1): ``building=*`` areas (not ``building=no``, not underground / ``layer<0``),
  ``building:part`` areas.
* road (2): ``highway=*`` lines buffered by :data:`ROAD_WIDTH_M` for their class (or their
  ``width`` tag), closed ``highway`` ways with ``area=yes``, ``area:highway=*`` areas;
  tunnels, covered and indoor ways are skipped.
* vegetation (3): :data:`VEGETATION_TAGS` areas, ``natural=tree_row`` lines (6 m) and
  ``natural=tree`` nodes (3 m radius).
* water (6): :data:`WATER_TAGS` areas, waterway lines buffered by :data:`WATERWAY_WIDTH_M`,
  and the sea: the side of ``natural=coastline`` ways that OSM puts on their right.
* everything else: ground (0).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mafs_tools.classes import SemanticClass
from mafs_tools.dataset import MapInfo, read_map_json, write_map_dir
from mafs_tools.dataset.atomic import atomic_write_bytes
from mafs_tools.dataset.layout import MapLayout
from mafs_tools.errors import FormatError, InputError, MissingFileError
from mafs_tools.geo import Bounds, MapGeoref
from mafs_tools.preview import label_preview_png
from mafs_tools.resources import check_memory
from mafs_tools.simulate.render import render_map_image

OSM_ATTRIBUTION = "© OpenStreetMap contributors (ODbL)"

PRECEDENCE: tuple[SemanticClass, ...] = (
    SemanticClass.VEGETATION,
    SemanticClass.WATER,
    SemanticClass.ROAD,
    SemanticClass.BUILDING,
)
"""Drawing order, lowest first: where features overlap the later class wins. Buildings
cover everything; roads cross water on bridges; ponds sit inside parks."""

ROAD_WIDTH_M: dict[str, float] = {
    "motorway": 14.0,
    "trunk": 12.0,
    "primary": 10.0,
    "secondary": 8.0,
    "tertiary": 7.0,
    "motorway_link": 6.0,
    "trunk_link": 6.0,
    "primary_link": 6.0,
    "secondary_link": 6.0,
    "tertiary_link": 5.0,
    "residential": 6.0,
    "unclassified": 6.0,
    "living_street": 5.0,
    "pedestrian": 5.0,
    "service": 4.0,
    "road": 5.0,
    "busway": 4.0,
    "track": 3.0,
    "cycleway": 2.0,
    "footway": 2.0,
    "path": 1.5,
    "bridleway": 2.0,
    "steps": 2.0,
    "trail": 1.5,
}
"""Full paved width per ``highway`` class, metres. Classes not listed are not roads
(``construction``, ``proposed``, ``corridor``, ``elevator``, ``platform``, ...)."""

WATERWAY_WIDTH_M: dict[str, float] = {
    "river": 20.0,
    "canal": 12.0,
    "stream": 3.0,
    "ditch": 1.5,
    "drain": 1.5,
}
"""Width per ``waterway`` line class, metres (``waterway=riverbank`` is an area)."""

VEGETATION_TAGS: dict[str, frozenset[str]] = {
    "landuse": frozenset(
        {
            "grass",
            "forest",
            "meadow",
            "orchard",
            "vineyard",
            "allotments",
            "village_green",
            "recreation_ground",
            "cemetery",
            "plant_nursery",
            "greenfield",
        }
    ),
    "leisure": frozenset({"park", "garden", "golf_course", "nature_reserve"}),
    "natural": frozenset({"wood", "scrub", "grassland", "heath", "wetland", "fell"}),
}

WATER_TAGS: dict[str, frozenset[str]] = {
    "natural": frozenset({"water", "bay", "strait"}),
    "waterway": frozenset({"riverbank", "dock", "boatyard"}),
    "landuse": frozenset({"reservoir", "basin", "salt_pond"}),
    "leisure": frozenset({"swimming_pool"}),
}

TREE_ROW_WIDTH_M = 6.0
TREE_RADIUS_M = 3.0

Ring = NDArray[np.float64]
"""(K, 2) float64 lon/lat vertices of a ring or line."""


@dataclass(frozen=True)
class Polygon:
    """An area: one outer ring and its holes, lon/lat."""

    outer: Ring
    inners: tuple[Ring, ...] = ()


@dataclass(frozen=True)
class Line:
    """A line with the full width it covers on the ground, metres."""

    coords: Ring
    width_m: float


@dataclass
class OsmFeatures:
    """The semantic features of an OSM extract, by class, in lon/lat."""

    polygons: dict[SemanticClass, list[Polygon]] = field(default_factory=dict)
    lines: dict[SemanticClass, list[Line]] = field(default_factory=dict)
    points: dict[SemanticClass, list[tuple[float, float, float]]] = field(default_factory=dict)
    coastlines: list[Ring] = field(default_factory=list)
    extent: Bounds | None = None

    def add_polygon(self, cls: SemanticClass, polygon: Polygon) -> None:
        self.polygons.setdefault(cls, []).append(polygon)

    def add_line(self, cls: SemanticClass, line: Line) -> None:
        self.lines.setdefault(cls, []).append(line)

    def count(self, cls: SemanticClass) -> int:
        return (
            len(self.polygons.get(cls, []))
            + len(self.lines.get(cls, []))
            + len(self.points.get(cls, []))
        )


# ----------------------------------------------------------------------------- tag rules


def _parse_width_m(value: str | None) -> float | None:
    if not value:
        return None
    text = value.strip().lower().removesuffix("m").strip()
    try:
        width = float(text)
    except ValueError:
        return None
    return width if 0 < width < 200 else None


def _is_hidden(tags: dict[str, str]) -> bool:
    """Underground, covered or indoor: not visible from above."""
    if tags.get("tunnel", "no") not in ("no",) or tags.get("covered") == "yes":
        return True
    if tags.get("indoor", "no") != "no" or tags.get("location") in ("underground", "indoor"):
        return True
    try:
        return int(float(tags.get("layer", "0"))) < 0
    except ValueError:
        return False


def area_class(tags: dict[str, str]) -> SemanticClass | None:
    """The class of an area with these tags, or None when it is not one we draw."""
    building = tags.get("building")
    if (building and building != "no") or tags.get("building:part", "no") != "no":
        return None if _is_hidden(tags) else SemanticClass.BUILDING
    if _is_hidden(tags):
        return None
    if tags.get("area:highway") or (tags.get("highway") and tags.get("area") == "yes"):
        return SemanticClass.ROAD
    if tags.get("amenity") == "parking" and tags.get("parking", "surface") == "surface":
        return SemanticClass.ROAD
    if "water" in tags and tags.get("natural") != "wetland":
        return SemanticClass.WATER
    for key, values in WATER_TAGS.items():
        if tags.get(key) in values:
            return SemanticClass.WATER
    for key, values in VEGETATION_TAGS.items():
        if tags.get(key) in values:
            return SemanticClass.VEGETATION
    return None


def line_feature(tags: dict[str, str]) -> tuple[SemanticClass, float] | None:
    """(class, width_m) of a line with these tags, or None."""
    if _is_hidden(tags) or tags.get("area") == "yes":
        return None
    highway = tags.get("highway")
    if highway in ROAD_WIDTH_M:
        return SemanticClass.ROAD, _parse_width_m(tags.get("width")) or ROAD_WIDTH_M[highway]
    waterway = tags.get("waterway")
    if waterway in WATERWAY_WIDTH_M and tags.get("tunnel") is None:
        return SemanticClass.WATER, _parse_width_m(tags.get("width")) or WATERWAY_WIDTH_M[waterway]
    if tags.get("natural") == "tree_row":
        return SemanticClass.VEGETATION, TREE_ROW_WIDTH_M
    return None


# ----------------------------------------------------------------------------- reading


def read_osm(path: str | os.PathLike[str]) -> OsmFeatures:
    """Read the semantic features of an ``.osm``, ``.osm.pbf`` or ``.osm.bz2`` file."""
    import osmium

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "OpenStreetMap file")
    name = path.name.lower()
    if not name.endswith((".osm", ".osm.pbf", ".pbf", ".osm.bz2", ".osm.gz", ".osc")):
        raise FormatError(f"{path}: not an OpenStreetMap file (.osm, .osm.pbf or .osm.bz2)")
    features = OsmFeatures()
    lon_range = [math.inf, -math.inf]
    lat_range = [math.inf, -math.inf]

    class Handler(osmium.SimpleHandler):
        def node(self, n: osmium.osm.Node) -> None:
            if not n.location.valid():
                return
            lon, lat = n.location.lon, n.location.lat
            lon_range[0], lon_range[1] = min(lon_range[0], lon), max(lon_range[1], lon)
            lat_range[0], lat_range[1] = min(lat_range[0], lat), max(lat_range[1], lat)
            if n.tags.get("natural") == "tree":
                features.points.setdefault(SemanticClass.VEGETATION, []).append(
                    (lon, lat, TREE_RADIUS_M)
                )

        def way(self, w: osmium.osm.Way) -> None:
            _add_way(features, w)

        def area(self, a: osmium.osm.Area) -> None:
            _add_area(features, a)

    try:
        Handler().apply_file(str(path), locations=True)
    except RuntimeError as exc:
        raise FormatError(f"{path}: cannot read OpenStreetMap data ({exc})") from None
    if lon_range[0] < lon_range[1] and lat_range[0] < lat_range[1]:
        features.extent = Bounds(lon_range[0], lat_range[0], lon_range[1], lat_range[1])
    else:
        raise FormatError(f"{path}: no nodes with locations: empty or not OpenStreetMap data")
    return features


def _ring_array(nodes: Any) -> Ring | None:
    """(K, 2) float64 lon, lat degrees of the located nodes of an osmium node list; None
    with fewer than 2."""
    coords = [(n.lon, n.lat) for n in nodes if n.location.valid()]
    return np.asarray(coords, dtype=np.float64) if len(coords) >= 2 else None


def _add_way(features: OsmFeatures, w: Any) -> None:
    """A coastline, or a line feature (road, river, hedge...) that is not a closed area."""
    tags = dict(w.tags)
    if tags.get("natural") == "coastline":
        coords = _ring_array(w.nodes)
        if coords is not None:
            features.coastlines.append(coords)
        return
    found = line_feature(tags)
    if found is None:
        return
    closed_area = w.is_closed() and area_class(tags) is not None
    if closed_area:
        return
    coords = _ring_array(w.nodes)
    if coords is not None:
        features.add_line(found[0], Line(coords, found[1]))


def _add_area(features: OsmFeatures, a: Any) -> None:
    """The polygons (outer rings with their holes) of an area of a mapped class."""
    tags = dict(a.tags)
    cls = area_class(tags)
    if cls is None:
        return
    for outer in a.outer_rings():
        outer_coords = _ring_array(outer)
        if outer_coords is None or len(outer_coords) < 3:
            continue
        inners = tuple(
            c
            for c in (_ring_array(inner) for inner in a.inner_rings(outer))
            if c is not None and len(c) >= 3
        )
        features.add_polygon(cls, Polygon(outer_coords, inners))


def header_bounds(path: str | os.PathLike[str]) -> Bounds | None:
    """The bounding box stored in the file header, when the file has one."""
    import osmium

    header = osmium.io.Reader(str(path), osmium.osm.osm_entity_bits.NOTHING).header()
    box = header.box()
    if not box.valid():
        return None
    return Bounds(box.bottom_left.lon, box.bottom_left.lat, box.top_right.lon, box.top_right.lat)


# ----------------------------------------------------------------------------- rasterising

_SHIFT = 4
_SCALE = 1 << _SHIFT


def _to_fixed(georef: MapGeoref, coords: Ring) -> NDArray[np.int32]:
    """lon/lat -> fixed-point pixel coordinates for cv2 drawing with ``shift=_SHIFT``.

    OpenCV samples pixel ``(i, j)`` at integer ``(i, j)``; our pixel centres lie at
    ``+0.5``, hence the half-pixel offset.
    """
    col, row = georef.lonlat_to_pixel(lon=coords[:, 0], lat=coords[:, 1])
    pts = np.stack([col - 0.5, row - 0.5], axis=1) * _SCALE
    limit = float(np.iinfo(np.int32).max // 4)
    return np.clip(np.round(pts), -limit, limit).astype(np.int32)


def _join_chains(lines: list[Ring]) -> list[Ring]:
    """Join coastline ways that share end nodes into longer chains (direction kept)."""
    chains = [line.copy() for line in lines]
    merged = True
    while merged:
        merged = False
        for i, a in enumerate(chains):
            for j, b in enumerate(chains):
                if i != j and np.array_equal(a[-1], b[0]):
                    chains[i] = np.vstack([a, b[1:]])
                    del chains[j]
                    merged = True
                    break
            if merged:
                break
    return chains


def _extend_to_edge(pixels: NDArray[np.float64], width: int, height: int) -> NDArray[np.float64]:
    """Extend an open chain's two ends straight to the nearest map edge.

    Extracts clip coastlines at their bounding box; the cut ends are joined to the map
    edge so that the coastline separates land from sea on the map.
    """

    def to_edge(point: NDArray[np.float64]) -> NDArray[np.float64]:
        col, row = point
        distances = (col, width - col, row, height - row)
        side = int(np.argmin(distances))
        margin = 2.0
        targets = (
            (-margin, row),
            (width + margin, row),
            (col, -margin),
            (col, height + margin),
        )
        return np.array(targets[side], dtype=np.float64)

    if np.array_equal(pixels[0], pixels[-1]):
        return pixels  # a closed island
    return np.vstack([to_edge(pixels[0]), pixels, to_edge(pixels[-1])])


def _coast_water_mask(georef: MapGeoref, coastlines: list[Ring]) -> NDArray[np.bool_]:
    """Pixels on the water side of coastlines (OSM: land on the left, water on the right).

    Coastlines are joined into chains, their cut ends extended to the map edge, and drawn
    as barriers; each connected region between them is water when more probe points just
    right of the coastline fall into it than just left of it.
    """
    import cv2

    height, width = georef.height, georef.width
    chains = []
    for coords in _join_chains(coastlines):
        col, row = georef.lonlat_to_pixel(lon=coords[:, 0], lat=coords[:, 1])
        chains.append(_extend_to_edge(np.stack([col, row], axis=1), width, height))
    barrier = np.zeros((height, width), dtype=np.uint8)
    for pixels in chains:
        pts = np.round((pixels - 0.5) * _SCALE).astype(np.int32)
        cv2.polylines(barrier, [pts], False, 1, 2, cv2.LINE_8, _SHIFT)
    count, regions = cv2.connectedComponents((barrier == 0).astype(np.uint8), connectivity=4)
    votes = np.zeros(count, dtype=np.int64)
    for pixels in chains:
        delta = np.diff(pixels, axis=0)
        length = np.hypot(delta[:, 0], delta[:, 1])
        keep = length > 1e-9
        mid = (pixels[:-1] + delta / 2)[keep]
        # Image rows grow southwards, so "right of the direction of travel" is (-dy, dx).
        right = np.stack([-delta[keep, 1], delta[keep, 0]], axis=1) / length[keep, None]
        for side, sign in ((right, 1), (-right, -1)):
            probe = np.round(mid + side * 4.0 - 0.5).astype(np.int64)
            inside = (
                (probe[:, 0] >= 0)
                & (probe[:, 0] < width)
                & (probe[:, 1] >= 0)
                & (probe[:, 1] < height)
            )
            np.add.at(votes, regions[probe[inside, 1], probe[inside, 0]], sign)
    votes[0] = 0  # the barrier itself
    mask = np.isin(regions, np.flatnonzero(votes > 0))
    # Barrier pixels take the class of their water neighbours.
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return mask | (grown & (barrier > 0))


def rasterize(features: OsmFeatures, georef: MapGeoref) -> NDArray[np.uint8]:
    """(H, W) uint8 ``mafs-sat`` class ids of ``features`` on ``georef``'s grid."""
    import cv2

    labels = np.zeros((georef.height, georef.width), dtype=np.uint8)
    for cls in PRECEDENCE:
        layer = np.zeros_like(labels)
        if cls == SemanticClass.WATER and features.coastlines:
            layer[_coast_water_mask(georef, features.coastlines)] = 1
        for polygon in features.polygons.get(cls, []):
            cv2.fillPoly(layer, [_to_fixed(georef, polygon.outer)], 1, cv2.LINE_8, _SHIFT)
            if polygon.inners:
                holes = [_to_fixed(georef, ring) for ring in polygon.inners]
                cv2.fillPoly(layer, holes, 0, cv2.LINE_8, _SHIFT)
        for line in features.lines.get(cls, []):
            pts = _to_fixed(georef, line.coords)
            lat = float(np.mean(line.coords[:, 1]))
            thickness = max(1, round(float(georef.meters_to_pixels(line.width_m, lat))))
            cv2.polylines(layer, [pts], False, 1, thickness, cv2.LINE_8, _SHIFT)
        for lon, lat, radius_m in features.points.get(cls, []):
            centre = _to_fixed(georef, np.array([[lon, lat]]))[0]
            radius = max(1, round(float(georef.meters_to_pixels(radius_m, lat)) * _SCALE))
            cv2.circle(layer, (int(centre[0]), int(centre[1])), radius, 1, -1, cv2.LINE_8, _SHIFT)
        labels[layer > 0] = int(cls)
    return labels


def class_shares(labels: NDArray[np.uint8]) -> dict[str, float]:
    """Share of pixels per class name (of the classes present in ``mafs-sat``)."""
    counts = np.bincount(labels.reshape(-1), minlength=256)
    total = max(int(counts.sum()), 1)
    return {
        cls.name.lower(): float(counts[int(cls)]) / total
        for cls in (
            SemanticClass.GROUND,
            SemanticClass.BUILDING,
            SemanticClass.ROAD,
            SemanticClass.VEGETATION,
            SemanticClass.WATER,
        )
    }


def map_info_for(
    osm_file: Path, map_dir: Path, features: OsmFeatures, zoom: int, bbox: Bounds | None
) -> MapInfo:
    """The grid of the map to write: the existing ``map.json`` of ``map_dir`` (with the OSM
    attribution added), or a new ``zoom`` grid over ``bbox`` (default: the extract's box)."""
    existing = MapLayout(map_dir).map_json
    if existing.is_file():
        if bbox is not None:
            raise InputError(f"{existing}: the map already has a grid; drop --bbox")
        info = read_map_json(existing)
        if OSM_ATTRIBUTION not in info.attribution:
            info = replace(info, attribution=(*info.attribution, OSM_ATTRIBUTION))
        return info
    bounds = bbox or header_bounds(osm_file) or features.extent
    if bounds is None:
        raise InputError(f"{osm_file}: no node has a location; pass --bbox W,S,E,N")
    return MapInfo(
        MapGeoref.from_bounds_at_zoom(bounds, zoom),
        attribution=(OSM_ATTRIBUTION,),
        extra={"label_source": f"openstreetmap:{osm_file.name}"},
    )


def check_covered(osm_file: Path, features: OsmFeatures, bounds: Bounds) -> None:
    """Refuse a map that lies entirely outside the extract's coverage (its header box, or
    the box of its nodes): it would be a complete-looking map of nothing but ground."""
    coverage = header_bounds(osm_file) or features.extent
    if coverage is None:
        return
    apart = (
        bounds.east <= coverage.west
        or bounds.west >= coverage.east
        or bounds.north <= coverage.south
        or bounds.south >= coverage.north
    )
    if apart:
        raise InputError(
            f"{osm_file}: the map (lon {bounds.west:.5f}..{bounds.east:.5f}, lat "
            f"{bounds.south:.5f}..{bounds.north:.5f}) lies outside the extract (lon "
            f"{coverage.west:.5f}..{coverage.east:.5f}, lat {coverage.south:.5f}.."
            f"{coverage.north:.5f}): it would hold only ground; use a box inside the extract"
        )


MAP_BYTES_PER_PIXEL = 6
"""Peak memory per map pixel, bytes: label.png (1), the rasteriser's masks and the PNG
encoder's copy."""
IMAGE_BYTES_PER_PIXEL = 16
"""More per pixel for ``--image``: the float RGB texture and its uint8 copy."""


def build_map_dir(
    osm_file: str | os.PathLike[str],
    map_dir: str | os.PathLike[str],
    zoom: int = 19,
    bbox: Bounds | None = None,
    image: bool = False,
    force: bool = False,
    log: Callable[[str], None] | None = None,
    max_memory: int | None = None,
) -> tuple[MapInfo, NDArray[np.uint8]]:
    """Rasterise ``osm_file`` into ``map_dir`` (``label.png``, ``label_preview.png``,
    ``map.json``; with ``image``, a rendered stand-in ``img.png``).

    Returns the map's info and its (H, W) uint8 ``mafs-sat`` labels. ``log`` receives a
    line before the (long) rasterisation. The map's memory is estimated first
    (:data:`MAP_BYTES_PER_PIXEL`) and refused over ``max_memory`` bytes (None: 80% of the
    available RAM).
    """
    osm_file, map_dir = Path(osm_file), Path(map_dir)
    layout = MapLayout(map_dir)
    label_path = layout.label_png
    if label_path.exists() and not force:
        raise InputError(f"{label_path}: already exists; pass --force to replace it")
    features = read_osm(osm_file)
    info = map_info_for(osm_file, map_dir, features, zoom, bbox)
    georef = info.georef
    check_covered(osm_file, features, georef.bounds)
    per_pixel = MAP_BYTES_PER_PIXEL + (IMAGE_BYTES_PER_PIXEL if image else 0)
    check_memory(
        float(georef.width) * georef.height * per_pixel,
        max_memory,
        f"a {georef.width}x{georef.height} px map at zoom {georef.zoom}",
    )
    if log is not None:
        log(f"rasterising {osm_file.name} onto {georef.width}x{georef.height} px")
    labels = rasterize(features, georef)
    rgb = None
    if image:
        rgb = render_map_image(labels, georef.meters_per_pixel)
        info = replace(
            info, extra={**info.extra, "image_source": "rendered from OpenStreetMap by mafs"}
        )
    write_map_dir(map_dir, info, image=rgb, labels=labels)
    atomic_write_bytes(layout.label_preview, label_preview_png(labels, title=osm_file.name))
    return info, labels
