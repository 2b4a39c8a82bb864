"""The estimated track as GIS files: GeoJSON, GPX and KML (WGS 84 longitude/latitude).

Each writer takes the run's per-frame estimates and writes one file atomically. The files
hold the estimate only, never the truth (that is ``scored.csv``). Coordinates are written
with full double precision, so a reader gets back the numbers of ``trajectory.csv``.

Every file is valid in its format whatever the run produced: a frame without a finite
position is left out of the track (GeoJSON keeps its feature with a null geometry), an
undefined number is JSON ``null`` or left out, and text (the route's folder name, frame
names) has the characters XML forbids (control characters, unpaired surrogates of a
non-UTF-8 file name) replaced by U+FFFD.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from localization.trajectory import FrameEstimate
from mafs_tools.dataset.atomic import atomic_write_text, finite_or_none, strict_json
from mafs_tools.dataset.layout import RunLayout

KML_NAMESPACE = "http://www.opengis.net/kml/2.2"


_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def clean_text(text: str) -> str:
    """``text`` with every character XML 1.0 cannot hold (control characters, unpaired
    surrogates) replaced by U+FFFD, so it is also valid UTF-8."""
    return _NOT_XML.sub("\ufffd", text)


def _rounded(value: float, digits: int) -> float | None:
    number = finite_or_none(float(value))
    return None if number is None else round(number, digits)


def has_position(point: FrameEstimate) -> bool:
    """Whether the frame's estimate is a finite longitude and latitude."""
    return math.isfinite(float(point.lat)) and math.isfinite(float(point.lon))


def point_properties(point: FrameEstimate) -> dict[str, Any]:
    """The per-frame properties every format carries (metres, degrees, seconds; None:
    undefined)."""
    return {
        "frame": clean_text(point.frame),
        "time_s": _rounded(point.time_s, 3),
        "alt_m": _rounded(point.alt_m, 2),
        "yaw_deg": _rounded(point.yaw_deg, 2),
        "converged": bool(point.converged),
        "spread_m": _rounded(point.spread_m, 2),
        "particles": int(point.particle_count),
    }


def trajectory_geojson(points: Sequence[FrameEstimate], name: str) -> dict[str, Any]:
    """A FeatureCollection: the track as a LineString, then one Point feature per frame
    (a frame without a finite position has a null geometry)."""
    name = clean_text(name)
    line = [[float(p.lon), float(p.lat)] for p in points if has_position(p)]
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": line},
            "properties": {"name": name, "kind": "track", "frames": len(points)},
        }
    ]
    for p in points:
        where = [float(p.lon), float(p.lat)]
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": where} if has_position(p) else None,
                "properties": {"kind": "frame", **point_properties(p)},
            }
        )
    return {"type": "FeatureCollection", "name": name, "features": features}


def write_geojson(path: Path, points: Sequence[FrameEstimate], name: str) -> Path:
    """``trajectory.geojson`` (RFC 7946: WGS 84, [lon, lat])."""
    return atomic_write_text(path, strict_json(trajectory_geojson(points, name), indent=1) + "\n")


def write_gpx(path: Path, points: Sequence[FrameEstimate], name: str) -> Path:
    """``trajectory.gpx``: one track, one segment, a point per frame (``ele``: altitude, m)."""
    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    gpx.creator = "mafs localize"
    track = gpxpy.gpx.GPXTrack(name=clean_text(name))
    segment = gpxpy.gpx.GPXTrackSegment()
    for p in filter(has_position, points):
        props = point_properties(p)
        segment.points.append(
            gpxpy.gpx.GPXTrackPoint(
                latitude=float(p.lat),
                longitude=float(p.lon),
                elevation=props["alt_m"],
                name=props["frame"],
                comment=(
                    f"t={props['time_s']}s yaw={props['yaw_deg']}deg "
                    f"converged={int(props['converged'])} spread={props['spread_m']}m"
                ),
            )
        )
    track.segments.append(segment)
    gpx.tracks.append(track)
    return atomic_write_text(path, gpx.to_xml())


def _kml_coordinates(points: Sequence[FrameEstimate]) -> str:
    """``lon,lat[,alt]`` of the frames with a position (no altitude where it is undefined)."""
    return " ".join(
        f"{float(p.lon)!r},{float(p.lat)!r}"
        + (f",{float(p.alt_m)!r}" if math.isfinite(float(p.alt_m)) else "")
        for p in points
        if has_position(p)
    )


def write_kml(path: Path, points: Sequence[FrameEstimate], name: str) -> Path:
    """``trajectory.kml``: a LineString placemark and a folder of per-frame point placemarks.

    Altitudes are metres above the take-off ground (``altitudeMode`` relativeToGround).
    """
    ET.register_namespace("", KML_NAMESPACE)
    ns = f"{{{KML_NAMESPACE}}}"
    name = clean_text(name)
    kml = ET.Element(f"{ns}kml")
    document = ET.SubElement(kml, f"{ns}Document")
    ET.SubElement(document, f"{ns}name").text = name
    track = ET.SubElement(document, f"{ns}Placemark")
    ET.SubElement(track, f"{ns}name").text = f"{name} (estimate)"
    line = ET.SubElement(track, f"{ns}LineString")
    ET.SubElement(line, f"{ns}altitudeMode").text = "relativeToGround"
    ET.SubElement(line, f"{ns}coordinates").text = _kml_coordinates(points)
    folder = ET.SubElement(document, f"{ns}Folder")
    ET.SubElement(folder, f"{ns}name").text = "frames"
    for p in points:
        placemark = ET.SubElement(folder, f"{ns}Placemark")
        ET.SubElement(placemark, f"{ns}name").text = clean_text(p.frame)
        extended = ET.SubElement(placemark, f"{ns}ExtendedData")
        for key, value in point_properties(p).items():
            data = ET.SubElement(extended, f"{ns}Data", name=key)
            ET.SubElement(data, f"{ns}value").text = "" if value is None else str(value)
        if not has_position(p):
            continue
        point = ET.SubElement(placemark, f"{ns}Point")
        ET.SubElement(point, f"{ns}altitudeMode").text = "relativeToGround"
        ET.SubElement(point, f"{ns}coordinates").text = _kml_coordinates([p])
    ET.indent(kml)
    text = ET.tostring(kml, encoding="unicode", xml_declaration=True)
    return atomic_write_text(path, text + "\n")


def write_gis(out: Path, points: Sequence[FrameEstimate], name: str) -> list[Path]:
    """All three: ``trajectory.geojson``, ``trajectory.gpx``, ``trajectory.kml`` in ``out``."""
    geojson, gpx, kml = RunLayout(out).gis_files
    return [
        write_geojson(geojson, points, name),
        write_gpx(gpx, points, name),
        write_kml(kml, points, name),
    ]
