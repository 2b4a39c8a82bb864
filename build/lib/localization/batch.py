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

from localization.filter import FilterConfig
from localization.run import localize_route, write_outputs
from localization.types import LocalizeOptions
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_text

DONE_FILE = "localize.yaml"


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


def is_finished(job: RouteJob) -> bool:
    done = job.out / DONE_FILE
    return done.is_file() and done.read_text(encoding="utf-8") == job.settings


def run_job(job: RouteJob) -> dict[str, Any]:
    """Localise ``job.route`` into ``job.out``; returns its headline metrics."""
    route = RouteDir.open(job.route)
    masks = None
    if job.model is not None and job.options.method == "swa":
        from mafs_tools.inference import Segmenter

        masks = Segmenter(job.model, device=job.options.device).route_masks(route)
    result = localize_route(route, job.config, job.options, masks=masks, progress=job.progress)
    write_outputs(job.out, route, result, plots=job.plots)
    atomic_write_text(job.out / DONE_FILE, job.settings)
    summary: dict[str, Any] = {"route": str(job.route), "out": str(job.out)}
    if result.metrics is not None:
        m = result.metrics
        summary |= {
            "rmse_m": round(m.rmse_m, 2),
            "median_m": round(m.median_m, 2),
            "recall_at_10": round(m.recall_at_10, 4),
            "fitting_frame": m.fitting_frame,
            "finish_time_s": round(m.finish_time_s, 2),
        }
    return summary
