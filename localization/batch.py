"""Localise many routes: one self-contained job per route, run anywhere.

A :class:`RouteJob` carries everything a worker needs (paths, the filter config, the
options); :func:`run_job` localises the route and writes its outputs, and last, atomically,
``localize.yaml`` (the settings it ran with). A job whose ``localize.yaml`` is there with
the same settings is finished and skipped, so an interrupted batch resumes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from localization.config import FilterConfig
from localization.measurement.swa import validation_confusion
from localization.plots import metrics_line
from localization.run import localize_route, run_label, semantic_weights, write_outputs
from localization.snapshots import ParticleRecorder, keeping_masks, write_snapshots
from localization.types import LocalizeOptions
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.dataset.layout import RunLayout
from mafs_tools.modelcard import read_validation


@dataclass(frozen=True)
class RouteJob:
    route: Path
    out: Path
    config: FilterConfig
    options: LocalizeOptions
    settings: str
    """The run's settings as ``--show-config`` prints them (the completion record)."""
    model: Path | None = None
    """An exported segmenter for the masks (None: the route's ``labels/``)."""
    plots: bool = True
    progress: bool = False
    save_particles: bool = False
    """Also write ``particles.npz`` (400 particles per frame) for ``mafs report``."""


def is_finished(job: RouteJob) -> bool:
    done = RunLayout(job.out).done_file
    return done.is_file() and done.read_text(encoding="utf-8") == job.settings


def run_job(job: RouteJob) -> dict[str, Any]:
    """Localise ``job.route`` into ``job.out``; returns its headline metrics."""
    route = RouteDir.open(job.route)
    layout = RunLayout(job.out)
    masks = None
    validation = None
    if job.model is not None and job.options.method == "swa":
        from mafs_tools.inference import Segmenter

        segmenter = Segmenter(job.model, device=job.options.device)
        masks = keeping_masks(
            segmenter.route_masks(route, soft=job.options.soft_masks),
            route.frames.frame,
            layout.masks_dir,
        )
        validation = segmenter.card.validation
    elif job.options.method == "swa" and route.layout.labels_confusion_json.is_file():
        validation = read_validation(route.layout.labels_confusion_json)
    confusion = validation_confusion(validation)
    recorder = ParticleRecorder(seed=job.options.seed) if job.save_particles else None
    result = localize_route(
        route,
        job.config,
        job.options,
        masks=masks,
        progress=job.progress,
        on_step=recorder.record if recorder is not None else None,
        confusion=confusion,
    )
    label = run_label(job.options.method, job.model)
    details: dict[str, Any] = {"model": str(job.model)} if job.model is not None else {}
    weights = semantic_weights(job.options, confusion)
    if weights is not None:
        details["semantic_weights"] = {c.name.lower(): round(w, 4) for c, w in weights.items()}
    write_outputs(job.out, route, result, plots=job.plots, label=label, details=details)
    if recorder is not None:
        write_snapshots(
            layout.snapshots, recorder.snapshots(route.frames.frame, result.semantic_map)
        )
    atomic_write_text(layout.done_file, job.settings)
    summary: dict[str, Any] = {"route": str(job.route), "out": str(job.out)}
    if result.metrics is not None:
        m = result.metrics
        summary |= {
            "label": label,
            "line": f"{label}: {metrics_line(m)}; {m.finish_time_s:.1f} s -> {job.out}",
            "rmse_m": round(m.rmse_m, 2),
            "rmse_all_m": round(m.rmse_all_m, 2),
            "median_m": round(m.median_m, 2),
            "recall_at_10": round(m.recall_at_10, 4),
            "fitting_frame": m.fitting_frame,
            "finish_time_s": round(m.finish_time_s, 2),
        }
    return summary
