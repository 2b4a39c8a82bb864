"""Geotagged photos: what a photo's EXIF and DJI XMP say about where it was taken.

Each photo is parsed once, at the edge, into a :class:`PhotoMeta` (Pillow's ``getexif``
and ``getxmp``; no hand-parsed bytes):

- position: EXIF GPS (``GPSLatitude``/``GPSLongitude`` with their N/S, E/W refs,
  ``GPSAltitude`` above sea level, negative with ``GPSAltitudeRef`` 1);
- height above take-off: DJI XMP ``drone-dji:RelativeAltitude``;
- heading of the image top: XMP ``GimbalYawDegree``, else ``FlightYawDegree``, else EXIF
  ``GPSImgDirection``, else EXIF ``GPSTrack`` (the receiver's course over ground);
- tilt: XMP ``GimbalPitchDegree`` (-90 = nadir) and ``GimbalRollDegree``;
- field of view: ``FocalLengthIn35mmFilm``, else ``FocalLength`` with the sensor width
  from ``FocalPlaneXResolution``, else with the sensor width of :data:`SENSOR_WIDTH_MM`;
- capture time: ``DateTimeOriginal`` (+ ``SubSecTimeOriginal``);
- EXIF ``Orientation``: sizes and field of view are those of the upright image.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from mafs_tools.errors import FormatError

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".tif", ".tiff")
"""File endings ``mafs extract PHOTO_DIR`` reads (any case)."""

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""The 35-mm equivalent focal length is defined on the frame diagonal (CIPA DC-008)."""

SENSOR_WIDTH_MM: dict[str, float] = {
    # EXIF Model -> sensor width in mm (the long side), for photos whose EXIF has a focal
    # length but neither a 35-mm equivalent nor FocalPlaneXResolution.
    "FC6310": 13.2,  # DJI Phantom 4 Pro (1")
    "FC6310S": 13.2,  # DJI Phantom 4 Pro V2.0
    "FC6310R": 13.2,  # DJI Phantom 4 RTK
    "FC330": 6.17,  # DJI Phantom 4 (1/2.3")
    "FC220": 6.17,  # DJI Mavic Pro (1/2.3")
    "L1D-20c": 13.2,  # DJI Mavic 2 Pro (1")
    "FC3411": 13.2,  # DJI Air 2S (1")
    "L2D-20c": 17.3,  # DJI Mavic 3 (4/3")
    "M3E": 17.3,  # DJI Mavic 3 Enterprise wide camera (4/3")
    "Canon PowerShot ELPH 300 HS": 6.17,  # 1/2.3"
}

# EXIF tag ids (Exif 2.32), by name.
_ORIENTATION = 0x0112
_MODEL = 0x0110
_DATETIME_ORIGINAL = 0x9003
_SUBSEC_ORIGINAL = 0x9291
_FOCAL_LENGTH = 0x920A
_FOCAL_35MM = 0xA405
_PIXEL_X_DIMENSION = 0xA002
_FOCAL_PLANE_X_RESOLUTION = 0xA20E
_FOCAL_PLANE_UNIT = 0xA210
_FOCAL_PLANE_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
"""FocalPlaneResolutionUnit -> millimetres (2 inch, 3 cm, 4 mm, 5 um)."""
_EXIF_IFD = 0x8769
_GPS_IFD = 0x8825
# GPS IFD tags.
_GPS_LAT_REF, _GPS_LAT, _GPS_LON_REF, _GPS_LON = 1, 2, 3, 4
_GPS_ALT_REF, _GPS_ALT, _GPS_STATUS = 5, 6, 9
_GPS_TRACK, _GPS_IMG_DIRECTION = 15, 17

_XMP_FIELDS = (
    "RelativeAltitude",
    "GimbalYawDegree",
    "FlightYawDegree",
    "GimbalPitchDegree",
    "GimbalRollDegree",
)
"""The DJI (``drone-dji``) XMP fields read."""


@dataclass(frozen=True)
class PhotoMeta:
    """What one photo says about itself; NaN (or None) where it says nothing.

    Degrees (WGS84 position, headings clockwise from north, gimbal angles) and metres.
    ``width``/``height``: pixels of the upright image (EXIF orientation applied);
    ``hfov_deg``: its horizontal field of view and ``hfov_source`` how it was found.
    """

    path: Path
    lat: float
    lon: float
    gps_alt_m: float
    relative_alt_m: float
    yaw_deg: float
    yaw_source: str
    """``gimbal``, ``drone``, ``exif_direction``, ``gps_track`` or ``unknown``."""
    pitch_deg: float
    roll_deg: float
    taken: datetime | None
    width: int
    height: int
    orientation: int
    model: str
    hfov_deg: float | None
    hfov_source: str

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat) and math.isfinite(self.lon)

    @property
    def tilt_deg(self) -> float:
        """Angle of the optical axis off nadir (gimbal pitch -90 and roll 0: 0); NaN when
        the photo records no gimbal pitch."""
        roll = self.roll_deg if math.isfinite(self.roll_deg) else 0.0
        return math.hypot(self.pitch_deg + 90.0, roll)


def is_photo(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in PHOTO_SUFFIXES


def list_photos(folder: str | os.PathLike[str]) -> list[Path]:
    """The photos directly inside ``folder`` (no subfolders), sorted by name."""
    return sorted((p for p in Path(folder).iterdir() if is_photo(p)), key=lambda p: p.name)


def _number(value: Any) -> float:
    """A float of an EXIF/XMP value (rational, int, ``"+12.5"`` text); NaN when not one."""
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return math.nan
    return number if math.isfinite(number) else math.nan


def _degrees(dms: Any, ref: Any, negative: str) -> float:
    """Decimal degrees of an EXIF (degrees, minutes, seconds) triple; ``negative`` is the
    reference letter (S or W) that makes it negative."""
    try:
        d, m, s = (_number(v) for v in dms)
    except (TypeError, ValueError):
        return math.nan
    value = d + m / 60.0 + s / 3600.0
    text = ref.decode("ascii", "replace") if isinstance(ref, bytes) else str(ref or "")
    return -value if text.strip().upper() == negative else value


def _gps(gps: dict[int, Any]) -> tuple[float, float, float]:
    """(lat, lon, altitude above sea level) of a GPS IFD; NaN where it has none (no fix,
    a void status, (0, 0) written by a camera without a fix, or out of range)."""
    status = gps.get(_GPS_STATUS)
    lat = _degrees(gps.get(_GPS_LAT), gps.get(_GPS_LAT_REF), "S")
    lon = _degrees(gps.get(_GPS_LON), gps.get(_GPS_LON_REF), "W")
    void = str(status).strip().upper() == "V" or (lat == 0 and lon == 0)
    if void or not (-90 <= lat <= 90 and -180 <= lon <= 180):
        lat = lon = math.nan
    alt = _number(gps.get(_GPS_ALT))
    if gps.get(_GPS_ALT_REF) in (1, b"\x01"):
        alt = -alt
    return lat, lon, alt


def _find(tree: Any, key: str) -> Any:
    """The first value stored under ``key`` anywhere in Pillow's nested XMP dict (DJI
    writes its fields as attributes of an ``rdf:Description``, other writers as elements,
    some with several descriptions)."""
    if isinstance(tree, dict):
        if key in tree and not isinstance(tree[key], (dict, list)):
            return tree[key]
        children = list(tree.values())
    elif isinstance(tree, list):
        children = tree
    else:
        return None
    for child in children:
        found = _find(child, key)
        if found is not None:
            return found
    return None


def read_xmp(image: Any) -> dict[str, float]:
    """The DJI XMP fields of an open Pillow image that has them, as floats."""
    # Pillow's getxmp parses with defusedxml and, without it, returns {} with a warning:
    # import it so a missing install fails loudly instead of dropping the DJI fields.
    from xml.etree.ElementTree import ParseError

    from defusedxml import DefusedXmlException

    if "xmp" not in image.info:
        return {}
    try:
        tree = image.getxmp()
    except (DefusedXmlException, ParseError, ValueError) as exc:  # entities, malformed XML
        raise FormatError(f"{image.filename}: unreadable XMP packet ({exc})") from None
    values = {key: _number(_find(tree, key)) for key in _XMP_FIELDS}
    return {key: value for key, value in values.items() if math.isfinite(value)}


def _capture_time(exif_ifd: dict[int, Any]) -> datetime | None:
    text = str(exif_ifd.get(_DATETIME_ORIGINAL) or "").strip().rstrip("\x00")
    try:
        taken = datetime.strptime(text, "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None
    subsec = str(exif_ifd.get(_SUBSEC_ORIGINAL) or "").strip().rstrip("\x00")
    if subsec.isdigit():
        taken = taken.replace(microsecond=min(999_999, round(float(f"0.{subsec}") * 1e6)))
    return taken


def hfov_from_focal(focal_mm: float, sensor_width_mm: float) -> float:
    """Horizontal field of view (degrees) of a pinhole of ``focal_mm`` on a sensor
    ``sensor_width_mm`` wide."""
    return math.degrees(2 * math.atan(sensor_width_mm / (2 * focal_mm)))


def _stored_hfov(
    exif_ifd: dict[int, Any], model: str, width: int, height: int
) -> tuple[float, str] | None:
    """Field of view across the stored (not yet rotated) width, and where it came from."""
    focal_35 = _number(exif_ifd.get(_FOCAL_35MM))
    if focal_35 > 0:
        width_35 = FULL_FRAME_DIAGONAL_MM * width / math.hypot(width, height)
        return hfov_from_focal(focal_35, width_35), "FocalLengthIn35mmFilm"
    focal = _number(exif_ifd.get(_FOCAL_LENGTH))
    if not focal > 0:
        return None
    per_unit = _number(exif_ifd.get(_FOCAL_PLANE_X_RESOLUTION))
    unit_mm = _FOCAL_PLANE_UNIT_MM.get(int(_number(exif_ifd.get(_FOCAL_PLANE_UNIT)) or 2))
    pixels = _number(exif_ifd.get(_PIXEL_X_DIMENSION))
    if per_unit > 0 and unit_mm is not None and pixels > 0:
        return hfov_from_focal(focal, pixels / per_unit * unit_mm), "FocalPlaneXResolution"
    sensor = SENSOR_WIDTH_MM.get(model)
    if sensor is not None:
        return hfov_from_focal(focal, sensor), f"camera table ({model})"
    return None


def _upright_hfov(hfov_deg: float, width: int, height: int, orientation: int) -> float:
    """The horizontal field of view once EXIF ``orientation`` is applied: for the four
    orientations that swap the axes (5..8), the stored image's vertical one."""
    if orientation not in (5, 6, 7, 8):
        return hfov_deg
    half = math.tan(math.radians(hfov_deg) / 2) * height / width
    return math.degrees(2 * math.atan(half))


def _heading(xmp: dict[str, float], gps: dict[int, Any]) -> tuple[float, str]:
    for value, source in (
        (xmp.get("GimbalYawDegree", math.nan), "gimbal"),
        (xmp.get("FlightYawDegree", math.nan), "drone"),
        (_number(gps.get(_GPS_IMG_DIRECTION)), "exif_direction"),
        (_number(gps.get(_GPS_TRACK)), "gps_track"),
    ):
        if math.isfinite(value):
            return value % 360.0, source
    return math.nan, "unknown"


def read_photo_meta(path: str | os.PathLike[str]) -> PhotoMeta:
    """Parse one photo's metadata (the pixels are not decoded).

    Raises :class:`FormatError` naming the file when it is not an image Pillow can open.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as image:
            exif = image.getexif()
            width, height = image.size
            xmp = read_xmp(image)
            # Read the sub-IFDs while the file is open (TIFF reads them from it lazily).
            exif_ifd = dict(exif.get_ifd(_EXIF_IFD))
            gps = dict(exif.get_ifd(_GPS_IFD))
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise FormatError(f"{path}: not a readable photo ({exc})") from None
    orientation = int(_number(exif.get(_ORIENTATION)) or 1)
    model = str(exif.get(_MODEL) or "").strip().rstrip("\x00")
    lat, lon, gps_alt = _gps(gps)
    yaw, yaw_source = _heading(xmp, gps)
    stored = _stored_hfov(exif_ifd, model, width, height)
    hfov = None if stored is None else _upright_hfov(stored[0], width, height, orientation)
    if orientation in (5, 6, 7, 8):
        width, height = height, width
    return PhotoMeta(
        path=path,
        lat=lat,
        lon=lon,
        gps_alt_m=gps_alt,
        relative_alt_m=xmp.get("RelativeAltitude", math.nan),
        yaw_deg=yaw,
        yaw_source=yaw_source,
        pitch_deg=xmp.get("GimbalPitchDegree", math.nan),
        roll_deg=xmp.get("GimbalRollDegree", math.nan),
        taken=_capture_time(exif_ifd),
        width=width,
        height=height,
        orientation=orientation,
        model=model,
        hfov_deg=hfov,
        hfov_source="" if stored is None else stored[1],
    )
