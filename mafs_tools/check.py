"""``mafs check``: validate route directories against the dataset layout contract.

Each check is a function that appends :class:`Finding` objects; they run in a fixed order
(:data:`CHECKS`) and later ones use what earlier ones parsed (the map, the frame table,
the camera), skipping what those could not read. Nothing stops at the first problem, so
one run reports everything wrong with a dataset.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from mafs_tools.camera import Camera
from mafs_tools.classes import UAV_SCHEMA
from mafs_tools.dataset.camera_json import read_camera_json
from mafs_tools.dataset.frames import FrameTable, is_bare_name, parse_telemetry_csv, read_gps_txt
from mafs_tools.dataset.labels import decode_image, image_size, label_values_outside
from mafs_tools.dataset.layout import (
    LABEL_TIF,
    MAP_GEOTIFF,
    MapLayout,
    RouteLayout,
)
from mafs_tools.dataset.manifest import MANIFEST_NAME, read_manifest, sha256_of
from mafs_tools.dataset.mapmeta import paper_height_to_pix, read_detail_txt
from mafs_tools.dataset.route import FRAME_SUFFIXES, MapDir, find_route_dirs
from mafs_tools.dataset.simulation import read_simulation_record
from mafs_tools.errors import MafsError
from mafs_tools.modelcard import read_validation

Severity = Literal["error", "warning"]


@dataclass(frozen=True)
class Finding:
    """One problem: its severity, the file, the line (1-based, header included) and what."""

    severity: Severity
    path: str
    message: str
    line: int | None = None

    def format(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else self.path
        return f"{self.severity}: {where}: {self.message}"


@dataclass
class RouteReport:
    """What checking one route directory found."""

    root: Path
    frames: int = 0
    findings: list[Finding] = field(default_factory=list)
    map_only: bool = False
    """``root`` is a map directory checked on its own."""

    def error(self, path: Path, message: str, line: int | None = None) -> None:
        self.findings.append(Finding("error", str(path), message, line))

    def warning(self, path: Path, message: str, line: int | None = None) -> None:
        self.findings.append(Finding("warning", str(path), message, line))

    def error_from(self, path: Path, exc: Exception) -> None:
        """An error whose message is ``exc``'s, without the ``path: `` it starts with."""
        self.error(path, str(exc).removeprefix(f"{path}: "))


@dataclass
class CheckReport:
    """The result of checking a path: one report per route directory found."""

    routes: list[RouteReport]

    @property
    def findings(self) -> list[Finding]:
        return [f for r in self.routes for f in r.findings]

    @property
    def errors(self) -> int:
        return sum(f.severity == "error" for f in self.findings)

    @property
    def warnings(self) -> int:
        return sum(f.severity == "warning" for f in self.findings)

    @property
    def ok(self) -> bool:
        return self.errors == 0 and bool(self.routes)

    def summary(self) -> str:
        frames = sum(r.frames for r in self.routes)
        head = f"{len(self.routes)} route director{'y' if len(self.routes) == 1 else 'ies'}"
        head += f", {frames} frames"
        if self.routes and all(r.map_only for r in self.routes):
            head = f"map directory {self.routes[0].root}"
        if not self.routes:
            return "error: no route directory found (a route directory holds map/ and route/)"
        if self.errors == 0:
            tail = f", {self.warnings} warnings" if self.warnings else ", no problems"
            return f"OK: {head}{tail}"
        return f"FAILED: {head}: {self.errors} errors, {self.warnings} warnings"

    def to_json(self) -> dict[str, object]:
        return {
            "ok": self.ok,
            "routes": [str(r.root) for r in self.routes],
            "frames": sum(r.frames for r in self.routes),
            "errors": self.errors,
            "warnings": self.warnings,
            "findings": [asdict(f) for f in self.findings],
        }


@dataclass
class _Context:
    report: RouteReport
    decode: bool
    layout: RouteLayout
    map_dir: MapDir | None = None
    frames: FrameTable | None = None
    frame_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    map_only: bool = False
    """The checked path is a map directory on its own (no route/)."""
    camera: Camera | None = None


def _image_shape(path: Path, decode: bool) -> tuple[int, int, int]:
    """(height, width, channels) of an image, decoding it fully when ``decode``."""
    if decode:
        array = decode_image(path)
        return array.shape[0], array.shape[1], 1 if array.ndim == 2 else array.shape[2]
    width, height = image_size(path)
    return height, width, 0


# ----------------------------------------------------------------------------- map checks


def check_map(ctx: _Context) -> None:
    report = ctx.report
    map_path = report.root if ctx.map_only else ctx.layout.map_dir
    if not map_path.is_dir():
        report.warning(
            map_path,
            "no map yet (add one with mafs osm, or copy a map/ folder in); positions not checked",
        )
        return
    try:
        ctx.map_dir = MapDir.open(map_path)
    except MafsError as exc:
        report.error_from(map_path, exc)
        return
    map_dir = ctx.map_dir
    g = map_dir.georef
    if map_dir.legacy:
        report.warning(map_path, "no map.json: georeference read from legacy detail.txt")
    elif not map_dir.layout.detail_txt.is_file():
        report.warning(
            map_dir.layout.detail_txt, "legacy detail.txt missing (written for compatibility)"
        )
    if map_dir.image_path is None:
        report.warning(
            map_dir.layout.image_png,
            "no satellite image (img.png or img.tif): a semantic-only map; SWA-PF runs on "
            "label.png, the RGB baselines (--method ncc|hist|mi|orb) need an image",
        )
    for path, is_label in ((map_dir.image_path, False), (map_dir.label_path, True)):
        if path is None:
            continue
        try:
            array = decode_image(path) if ctx.decode or is_label else None
        except MafsError as exc:
            report.error_from(path, exc)
            continue
        height, width = array.shape[:2] if array is not None else image_size(path)[::-1]
        if (width, height) != (g.width, g.height):
            report.error(
                path, f"size {width}x{height} does not match map georeference {g.width}x{g.height}"
            )
        if is_label and array is not None:
            if array.ndim != 2 or array.dtype != np.uint8:
                report.error(
                    path,
                    f"label image must be single-channel 8-bit, got {array.shape} {array.dtype}",
                )
            else:
                bad = label_values_outside(array, map_dir.info.label_schema)
                if bad:
                    report.error(
                        path, f"values {bad} are not {map_dir.info.label_schema} class ids"
                    )
    check_map_geotiffs(ctx, map_dir)


def check_map_geotiffs(ctx: _Context, map_dir: MapDir) -> None:
    """``img.tif`` and ``label.tif`` must have the grid of ``map.json`` (size, CRS, bounds);
    ``label.tif`` must hold the class ids of ``label.png``."""
    from mafs_tools.tiles.geotiff import georefs_agree, read_geotiff_georef, read_geotiff_pixels

    for name in (MAP_GEOTIFF, LABEL_TIF):
        path = map_dir.path / name
        if not path.is_file():
            continue
        try:
            georef = read_geotiff_georef(path)
        except MafsError as exc:
            ctx.report.error_from(path, exc)
            continue
        problem = georefs_agree(georef, map_dir.georef)
        if problem is not None:
            ctx.report.error(path, f"disagrees with map.json: {problem}")
            continue
        if name == LABEL_TIF and ctx.decode and map_dir.label_path is not None:
            try:
                labels = read_geotiff_pixels(path)
            except MafsError as exc:  # truncated, or over the image limit
                ctx.report.error_from(path, exc)
                continue
            if labels.shape != (georef.height, georef.width) or not np.array_equal(
                labels, decode_image(map_dir.label_path)
            ):
                ctx.report.error(path, "class ids differ from label.png")


# ----------------------------------------------------------------------------- route checks


def check_frame_table(ctx: _Context) -> None:
    report = ctx.report
    telemetry, gps = ctx.layout.telemetry_csv, ctx.layout.gps_txt
    if telemetry.is_file():
        table, issues = parse_telemetry_csv(telemetry)
        for issue in issues:
            report.error(telemetry, issue.message, issue.line)
        ctx.frames = table
        if not gps.is_file():
            report.warning(gps, "legacy gps.txt missing (written for compatibility)")
    elif gps.is_file():
        try:
            ctx.frames = read_gps_txt(gps)
        except MafsError as exc:
            report.error_from(gps, exc)
            return
        for issue in ctx.frames.validation_issues():
            if "time_s" not in issue.message:
                report.error(gps, issue.message, issue.line - 1)
    else:
        report.error(telemetry, "missing (nor a legacy gps.txt)")
    if ctx.frames is not None:
        report.frames = len(ctx.frames)
        unknown = int(ctx.frames.yaw_unknown.sum())
        if unknown:
            report.warning(
                telemetry,
                f"{unknown} of {len(ctx.frames)} frames have no yaw (yaw_source=unknown): "
                "localisation starts with the heading unknown",
            )


def check_camera(ctx: _Context) -> None:
    path = ctx.layout.camera_json
    if not path.is_file():
        if ctx.layout.telemetry_csv.is_file():
            ctx.report.error(path, "missing: the camera model is required with telemetry.csv")
        else:
            ctx.report.warning(path, "missing (legacy route): localisation needs --hfov")
        return
    try:
        camera = read_camera_json(path)
    except MafsError as exc:
        ctx.report.error_from(path, exc)
        return
    ctx.camera = camera
    _check_frame_sizes(ctx, camera)


def _check_frame_sizes(ctx: _Context, camera: Camera) -> None:
    """The frames share one size, which is camera.json's or a smaller copy of it with the
    same aspect (resized frames keep the field of view; a larger frame, or another aspect,
    means camera.json describes another camera)."""
    sizes = iter(ctx.frame_sizes.items())
    first = next(sizes, None)
    if first is None:
        return
    width, height = first[1]
    for name, size in sizes:
        if size != (width, height):
            ctx.report.error(
                ctx.layout.frame_path(name),
                f"size {size[0]}x{size[1]} differs from {first[0]}'s {width}x{height}: a "
                "route's frames share one size",
            )
            break
    where = ctx.layout.frame_path(first[0])
    native = f"camera.json {camera.width}x{camera.height}"
    if abs(height / width - camera.aspect) > 0.01:
        ctx.report.error(where, f"aspect {width}x{height} differs from {native}")
    elif width > camera.width or height > camera.height:
        ctx.report.error(
            where,
            f"size {width}x{height} is larger than the native size in {native}: frames may be "
            "smaller copies, so camera.json describes another camera; fix its width and height",
        )


def check_paper_detail(ctx: _Context) -> None:
    """``map/detail.txt`` in either form: the public release's, or mafs's (with
    ``map_pixels_per_m``). Where the route has ``camera.json`` and frames, its
    ``height_to_pix`` should be the paper code's window scale for them (within 2 %)."""
    if ctx.map_dir is None or ctx.map_dir.legacy:
        return  # a legacy map was read from detail.txt already
    path = ctx.map_dir.layout.detail_txt
    if not path.is_file():
        return
    try:
        detail = read_detail_txt(path)
    except MafsError as exc:
        ctx.report.error_from(path, exc)
        return
    if ctx.camera is None or not ctx.frame_sizes or detail.height_to_pix is None:
        return
    frame_size = next(iter(ctx.frame_sizes.values()))
    expected = paper_height_to_pix(ctx.camera, frame_size, ctx.map_dir.georef.meters_per_pixel)
    if abs(detail.height_to_pix / expected - 1) > 0.02:
        ctx.report.warning(
            path,
            f"height_to_pix {detail.height_to_pix:g} is not the paper code's window scale for "
            f"this route's camera and {frame_size[0]}x{frame_size[1]} frames ({expected:.4f}): "
            "the paper's code would compare the wrong ground (see docs/paper-code.md)",
        )


def check_positions(ctx: _Context) -> None:
    if ctx.frames is None or ctx.map_dir is None or len(ctx.frames) == 0:
        return
    table = ctx.frames
    finite = np.isfinite(table.lat) & np.isfinite(table.lon)
    col, row = ctx.map_dir.georef.lonlat_to_pixel(
        lon=np.where(finite, table.lon, 0), lat=np.where(finite, table.lat, 0)
    )
    outside = finite & ~ctx.map_dir.georef.contains_pixel(col, row)
    source = ctx.layout.telemetry_csv
    offset = 2  # header line, 1-based
    if not source.is_file():
        source, offset = ctx.layout.gps_txt, 1
    for i in np.flatnonzero(outside):
        ctx.report.error(
            source,
            f"position lat={table.lat[i]:.7f} lon={table.lon[i]:.7f} of {table.frame[i]} "
            "is outside the map",
            int(i) + offset,
        )


def check_frames(ctx: _Context) -> None:
    report = ctx.report
    route = ctx.layout.route_dir
    listed = set(ctx.frames.frame) if ctx.frames is not None else set()
    if ctx.frames is not None:
        for name in ctx.frames.frame:
            if not is_bare_name(name):
                continue  # reported with its telemetry line; never read outside route/
            path = ctx.layout.frame_path(name)
            if not path.is_file():
                report.error(path, "frame listed in the telemetry but missing on disk")
                continue
            try:
                height, width, _ = _image_shape(path, ctx.decode)
            except MafsError as exc:
                report.error_from(path, exc)
                continue
            ctx.frame_sizes[name] = (width, height)
    on_disk = sorted(
        p.name for p in route.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES
    )
    for name in on_disk:
        if ctx.frames is not None and name not in listed:
            report.error(route / name, "frame on disk but not listed in the telemetry")


def check_temp_files(ctx: _Context) -> None:
    """Stale ``*.part`` files: what an interrupted atomic write leaves behind."""
    for path in sorted(ctx.report.root.rglob("*.part")):
        if path.is_file():
            ctx.report.warning(
                path,
                "stale temporary file of an interrupted write; rerun the command that wrote "
                "this route (it cleans them) or delete it",
            )


def check_frame_labels(ctx: _Context) -> None:
    labels_dir = ctx.layout.labels_dir
    if not labels_dir.is_dir():
        return
    by_stem = {Path(name).stem: name for name in ctx.frame_sizes}
    listed_stems = {Path(n).stem for n in ctx.frames.frame} if ctx.frames is not None else set()
    if ctx.layout.labels_confusion_json.is_file():
        try:
            read_validation(ctx.layout.labels_confusion_json)
        except MafsError as exc:
            ctx.report.error_from(ctx.layout.labels_confusion_json, exc)
    for path in sorted(labels_dir.glob("*.png")):
        if path.stem not in listed_stems:
            ctx.report.warning(path, "label of a frame that is not listed")
        try:
            labels = decode_image(path)
        except MafsError as exc:
            ctx.report.error_from(path, exc)
            continue
        if labels.ndim != 2 or labels.dtype != np.uint8:
            ctx.report.error(path, f"label image must be single-channel 8-bit, got {labels.shape}")
            continue
        bad = label_values_outside(labels, UAV_SCHEMA)
        if bad:
            ctx.report.error(path, f"values {bad} are not {UAV_SCHEMA} class ids")
        frame = by_stem.get(path.stem)
        if frame is not None and ctx.frame_sizes[frame] != (labels.shape[1], labels.shape[0]):
            w, h = ctx.frame_sizes[frame]
            ctx.report.error(
                path, f"size {labels.shape[1]}x{labels.shape[0]} differs from frame {w}x{h}"
            )


def check_manifest(ctx: _Context) -> None:
    root = ctx.report.root
    path = root / MANIFEST_NAME
    if not path.is_file():
        return
    try:
        entries = read_manifest(path)
    except MafsError as exc:
        ctx.report.error_from(path, exc)
        return
    named = set()
    for entry in entries:
        named.add(entry.path)
        target = root / entry.path
        if not target.is_file():
            ctx.report.error(path, f"{entry.path}: listed in the manifest but missing")
        elif target.stat().st_size != entry.size:
            ctx.report.error(
                target, f"size {target.stat().st_size} differs from manifest {entry.size}"
            )
        elif sha256_of(target) != entry.sha256:
            ctx.report.error(target, "sha256 differs from manifest.json (file changed or corrupt)")
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if rel != MANIFEST_NAME and rel not in named and not file.name.endswith(".part"):
            ctx.report.warning(file, "not listed in manifest.json")


CHECKS: tuple[Callable[[_Context], None], ...] = (
    check_map,
    check_frame_table,
    check_frames,
    check_camera,
    check_paper_detail,
    check_positions,
    check_frame_labels,
    check_temp_files,
    check_manifest,
)
"""The checks, in the order they run (later ones use what earlier ones parsed)."""


def _incomplete_simulation(root: Path) -> Path | None:
    """``simulation.json`` when it says the simulation did not finish, else None."""
    path = RouteLayout(root).simulation_json
    if not path.is_file():
        return None
    try:
        record = read_simulation_record(path)
    except (OSError, MafsError):
        return None
    return None if record.finished else path


def check_route(root: str | os.PathLike[str], decode: bool = True) -> RouteReport:
    """Run every check on one route directory; an interrupted simulation is one finding
    (its half-written files would otherwise each raise their own)."""
    ctx = _Context(RouteReport(Path(root)), decode, RouteLayout.at(root))
    marker = _incomplete_simulation(ctx.report.root)
    if marker is not None:
        ctx.report.error(
            marker,
            "incomplete simulation (interrupted); rerun the same mafs simulate command to "
            "resume it, or pass --force to start over",
        )
        return ctx.report
    for check in CHECKS:
        check(ctx)
    return ctx.report


def is_map_dir(path: Path) -> bool:
    """A ``map/`` folder on its own: georeference or GeoTIFF, no ``route/``."""
    layout = MapLayout(path)
    return not RouteLayout(path).route_dir.is_dir() and (
        layout.is_map or layout.image_tif.is_file()
    )


def check_map_only(root: str | os.PathLike[str], decode: bool = True) -> RouteReport:
    """Check a map directory on its own (what ``mafs tiles`` and ``mafs osm`` write)."""
    ctx = _Context(
        RouteReport(Path(root), map_only=True), decode, RouteLayout.at(root), map_only=True
    )
    check_map(ctx)
    check_paper_detail(ctx)
    return ctx.report


def check_path(path: str | os.PathLike[str], decode: bool = True) -> CheckReport:
    """Check ``path``: a route directory, a tree of them, or a map directory on its own."""
    if is_map_dir(Path(path)):
        return CheckReport([check_map_only(path, decode)])
    return CheckReport([check_route(root, decode) for root in find_route_dirs(path)])


def iter_lines(report: CheckReport) -> Iterable[str]:
    """Human-readable lines: every finding, then the one-line summary."""
    for finding in report.findings:
        yield finding.format()
    yield report.summary()
