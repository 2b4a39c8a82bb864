"""``mafs segment``'s work: which label PNGs an exported model writes where, guarded.

A map directory gets ``label.png`` and ``label.tif``; a route directory gets
``route/labels/<stem>.png`` per frame; a folder of images (or one image) gets
``labels/<stem>.png`` beside them. Before any pixel is read, the plan is checked
(:func:`check_plan`): no two images share one mask (``a.jpg`` and ``a.png``), no mask is
one of the inputs, and nothing that exists is replaced without ``force``. When a finished
route's files are replaced, its ``manifest.json`` is brought up to date, so ``mafs check``
still passes. Beside the frames' masks goes ``confusion.json``, the model card's
validation (confusion matrix, per-class IoU), which ``mafs localize --masks`` weighs SWA's
classes by; a model without one removes a stale one (it described other masks).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.dataset.guard import check_distinct_outputs, check_not_inputs, refuse_existing
from mafs_tools.dataset.layout import LABELS_CONFUSION_FILE, LABELS_DIR, MapLayout, label_path_for
from mafs_tools.dataset.manifest import MANIFEST_NAME, update_manifest
from mafs_tools.dataset.route import is_route_dir
from mafs_tools.errors import InputError
from mafs_tools.inference import Segmenter

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif")
"""Image files ``mafs segment`` picks from a folder."""


@dataclass(frozen=True)
class LabelJob:
    """One image to segment and the label PNG its class ids go to."""

    source: Path
    destination: Path


@dataclass(frozen=True)
class SegmentPlan:
    """The label PNGs of one ``mafs segment`` run: ``jobs`` in order, the ``folder`` they
    go to, and the route whose manifest lists them (None: no manifest to keep)."""

    jobs: tuple[LabelJob, ...]
    folder: Path
    manifest_root: Path | None = None


def is_map_dir(path: Path) -> bool:
    """A map folder: ``map.json`` (or the legacy ``detail.txt``) in it."""
    return MapLayout(path).is_map


def _manifest_root(root: Path) -> Path | None:
    return root if (root / MANIFEST_NAME).is_file() else None


def plan_frames(target: Path, out: Path | None) -> SegmentPlan:
    """The masks of a route's frames (default ``route/labels/``) or of an image folder or
    image (default ``labels/`` beside them)."""
    if is_route_dir(target):
        route = RouteDir.open(target)
        folder = out or route.layout.labels_dir
        jobs = tuple(
            LabelJob(route.frame_path(i), label_path_for(folder, route.frames.frame[i]))
            for i in range(len(route.frames))
        )
        return SegmentPlan(jobs, folder, _manifest_root(target) if out is None else None)
    if target.is_file():
        images = [target]
    else:
        images = sorted(
            p for p in target.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
    if not images:
        raise InputError(f"{target}: no images to segment ({', '.join(IMAGE_SUFFIXES)})")
    folder = out or (target.parent if target.is_file() else target) / LABELS_DIR
    return SegmentPlan(tuple(LabelJob(p, label_path_for(folder, p.name)) for p in images), folder)


def plan_map(map_dir: MapDir, out: Path | None) -> SegmentPlan:
    """``label.png`` (and ``label.tif`` beside it) of a map, in the map folder or ``out``."""
    target = MapLayout(out or map_dir.path)
    source = map_dir.image_path or map_dir.layout.image_png
    jobs = (LabelJob(source, target.label_png), LabelJob(source, target.label_tif))
    folder = target.path
    parent = map_dir.path.parent
    root = _manifest_root(parent) if out is None and is_route_dir(parent) else None
    return SegmentPlan(jobs, folder, root)


def check_plan(plan: SegmentPlan, inputs: Iterable[Path], force: bool) -> None:
    """Refuse, before anything is read or written: two images with one mask, a mask that
    is one of ``inputs`` (the model, its card, the images), and without ``force`` any mask
    that exists already."""
    check_distinct_outputs((job.source, job.destination) for job in plan.jobs)
    sources = [*inputs, *(job.source for job in plan.jobs)]
    check_not_inputs([job.destination for job in plan.jobs], sources, option="mask")
    refuse_existing([job.destination for job in plan.jobs], force)


def segment_frames(segmenter: Segmenter, plan: SegmentPlan, batch: int) -> int:
    """Segment every job of ``plan`` in batches of ``batch`` images (progress bar); returns
    how many masks were written."""
    from tqdm import tqdm

    from mafs_tools.dataset.labels import decode_image, write_label_png

    jobs = plan.jobs
    written: list[Path] = []
    for start in tqdm(range(0, len(jobs), batch), desc="segment", unit="batch"):
        chunk = jobs[start : start + batch]
        frames = []
        for job in chunk:
            image = decode_image(job.source)
            frames.append(image[..., :3] if image.ndim == 3 else image[..., None].repeat(3, 2))
        for job, mask in zip(chunk, segmenter.segment(frames), strict=True):
            written.append(write_label_png(job.destination, mask))
    written.append(_write_confusion(segmenter, plan.folder))
    if plan.manifest_root is not None:
        update_manifest(plan.manifest_root, written)
    return len(written)


def _write_confusion(segmenter: Segmenter, folder: Path) -> Path:
    """``folder/confusion.json`` from the model card's validation, or no such file when the
    card has none; returns its path (for the manifest, which drops a removed file)."""
    from mafs_tools.modelcard import write_validation

    path = folder / LABELS_CONFUSION_FILE
    if segmenter.card.validation is not None:
        write_validation(path, segmenter.card.validation)
    else:
        path.unlink(missing_ok=True)
    return path


def segment_map(
    segmenter: Segmenter, map_dir: MapDir, plan: SegmentPlan, overlap: int, batch: int
) -> tuple[int, int]:
    """Segment the whole map in overlapping tiles into the plan's ``label.png`` and
    ``label.tif`` (GeoTIFF with the map's georeference); returns (width, height) px."""
    from mafs_tools.classes import SAT_SCHEMA, uav_to_sat_lut
    from mafs_tools.dataset.labels import write_label_png
    from mafs_tools.tiles.geotiff import write_geotiff

    labels = segmenter.segment_tiled(
        map_dir.read_image(), overlap=overlap, batch=batch, progress=True
    )
    if map_dir.info.label_schema == SAT_SCHEMA:
        labels = uav_to_sat_lut()[labels]  # roof -> building, vehicle -> road
    png, tif = (job.destination for job in plan.jobs)
    written = [write_label_png(png, labels), write_geotiff(tif, labels, map_dir.georef)]
    if plan.manifest_root is not None:
        update_manifest(plan.manifest_root, written)
    return labels.shape[1], labels.shape[0]
