"""The estimated track as GIS files: GeoJSON, GPX and KML (WGS 84 longitude/latitude).

Each writer takes the run's per-frame estimates and writes one file atomically. The files
hold the estimate only, never the truth (that is ``scored.csv``). Coordinates are written
with full double precision, so a reader gets back the numbers of ``trajectory.csv``.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from mafs_tools.dataset.atomic import atomic_write_text

KML_NAMESPACE = "http://www.opengis.net/kml/2.2"


class TrackPoint(Protocol):
    """What the writers read of one frame's estimate (``localization.run.FrameEstimate``)."""

    @property
    def frame(self) -> str: ...
    @property
    def time_s(self) -> float: ...
    @property
    def lat(self) -> float: ...
    @property
    def lon(self) -> float: ...
    @property
    def alt_m(self) -> float: ...
    @property
    def yaw_deg(self) -> float: ...
    @property
    def converged(self) -> bool: ...
    @property
    def spread_m(self) -> float: ...
    @property
    def particles(self) -> int: ...


def point_properties(point: TrackPoint) -> dict[str, Any]:
    """The per-frame properties every format carries (metres, degrees, seconds)."""
    return {
        "frame": point.frame,
        "time_s": round(float(point.time_s), 3),
        "alt_m": round(float(point.alt_m), 2),
        "yaw_deg": round(float(point.yaw_deg), 2),
        "converged": bool(point.converged),
        "spread_m": round(float(point.spread_m), 2),
        "particles": int(point.particles),
    }


def trajectory_geojson(points: Sequence[TrackPoint], name: str) -> dict[str, Any]:
    """A FeatureCollection: the track as a LineString, then one Point feature per frame."""
    line = [[float(p.lon), float(p.lat)] for p in points]
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": line},
            "properties": {"name": name, "kind": "track", "frames": len(points)},
        }
    ]
    for p in points:
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [float(p.lon), float(p.lat)]},
                "properties": {"kind": "frame", **point_properties(p)},
            }
        )
    return {"type": "FeatureCollection", "name": name, "features": features}


def write_geojson(path: Path, points: Sequence[TrackPoint], name: str) -> Path:
    """``trajectory.geojson`` (RFC 7946: WGS 84, [lon, lat])."""
    return atomic_write_text(path, json.dumps(trajectory_geojson(points, name), indent=1) + "\n")


def write_gpx(path: Path, points: Sequence[TrackPoint], name: str) -> Path:
    """``trajectory.gpx``: one track, one segment, a point per frame (``ele``: altitude, m)."""
    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    gpx.creator = "mafs localize"
    track = gpxpy.gpx.GPXTrack(name=name)
    segment = gpxpy.gpx.GPXTrackSegment()
    for p in points:
        props = point_properties(p)
        segment.points.append(
            gpxpy.gpx.GPXTrackPoint(
                latitude=float(p.lat),
                longitude=float(p.lon),
                elevation=float(p.alt_m),
                name=p.frame,
                comment=(
                    f"t={props['time_s']}s yaw={props['yaw_deg']}deg "
                    f"converged={int(props['converged'])} spread={props['spread_m']}m"
                ),
            )
        )
    track.segments.append(segment)
    gpx.tracks.append(track)
    return atomic_write_text(path, gpx.to_xml())


def _kml_coordinates(points: Sequence[TrackPoint]) -> str:
    return " ".join(f"{float(p.lon)!r},{float(p.lat)!r},{float(p.alt_m)!r}" for p in points)


def write_kml(path: Path, points: Sequence[TrackPoint], name: str) -> Path:
    """``trajectory.kml``: a LineString placemark and a folder of per-frame point placemarks.

    Altitudes are metres above the take-off ground (``altitudeMode`` relativeToGround).
    """
    ET.register_namespace("", KML_NAMESPACE)
    ns = f"{{{KML_NAMESPACE}}}"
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
        ET.SubElement(placemark, f"{ns}name").text = p.frame
        extended = ET.SubElement(placemark, f"{ns}ExtendedData")
        for key, value in point_properties(p).items():
            data = ET.SubElement(extended, f"{ns}Data", name=key)
            ET.SubElement(data, f"{ns}value").text = str(value)
        point = ET.SubElement(placemark, f"{ns}Point")
        ET.SubElement(point, f"{ns}altitudeMode").text = "relativeToGround"
        ET.SubElement(point, f"{ns}coordinates").text = _kml_coordinates([p])
    ET.indent(kml)
    text = ET.tostring(kml, encoding="unicode", xml_declaration=True)
    return atomic_write_text(path, text + "\n")


def write_gis(out: Path, points: Sequence[TrackPoint], name: str) -> list[Path]:
    """All three: ``trajectory.geojson``, ``trajectory.gpx``, ``trajectory.kml`` in ``out``."""
    return [
        write_geojson(out / "trajectory.geojson", points, name),
        write_gpx(out / "trajectory.gpx", points, name),
        write_kml(out / "trajectory.kml", points, name),
    ]
