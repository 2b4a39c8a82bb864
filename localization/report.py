"""``mafs report``: one self-contained HTML page of one or more ``mafs localize`` runs.

Everything is inline (PNG/GIF images as base64 data URIs, no scripts, no external links),
so the file opens offline and can be mailed. A run directory is read as ``mafs localize``
wrote it: ``metrics.json`` and ``trajectory.csv`` are required; ``scored.csv``,
``particles.npz`` (``--save-particles``), ``masks/`` (the model's masks of sampled frames)
and the route named in ``metrics.json`` add sections when present. Training runs
(``log.csv`` of ``mafs train``) add the training curves.

Every number of a run shown in the page is a ``metrics.json`` value formatted by
:func:`format_value`; cells carry ``data-run`` / ``data-key`` attributes so that a reader
(or a test) can check them.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization.plots import ErrorSeries, draw_errors
from localization.report_inputs import (
    Run,
    TrainingLog,
    read_run,
    read_training_log,
)
from localization.snapshots import MASK_SAMPLES, ParticleSnapshots, mask_sample_indices
from mafs_tools.classes import colourise
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.dataset.guard import check_not_inputs, check_output_apart
from mafs_tools.dataset.layout import TRAINING_LOG, RunLayout
from mafs_tools.errors import DatasetError

PAPER_TABLE_II: dict[str, dict[str, float | None]] = {
    "SIFT": {"fitting_time_s": 1630, "finish_time_s": 3338, "rmse_m": 62.825,
             "recall_at_10": 0.0, "median_m": 38.82},
    "MI": {"fitting_time_s": 433, "finish_time_s": 1301, "rmse_m": 21.775,
           "recall_at_10": 0.05263, "median_m": 14.82},
    "HIST": {"fitting_time_s": 143, "finish_time_s": 524, "rmse_m": 14.317,
             "recall_at_10": 0.09210, "median_m": 12.12},
    "AKAZE": {"fitting_time_s": 371, "finish_time_s": 858, "rmse_m": 16.401,
              "recall_at_10": 0.34210, "median_m": 11.77},
    "BRISK": {"fitting_time_s": 1191, "finish_time_s": 3028, "rmse_m": 16.469,
              "recall_at_10": 0.06578, "median_m": 16.02},
    "ORB": {"fitting_time_s": 90, "finish_time_s": 299, "rmse_m": 21.11,
            "recall_at_10": 0.07894, "median_m": 17.57},
    "SWA-PF": {"fitting_time_s": 7, "finish_time_s": 25, "rmse_m": 6.5685,
               "recall_at_10": 0.97368, "median_m": 6.653},
}  # fmt: skip
"""Table II of the paper (MAFS-10, 200 m; times on the authors' GPU). Recall as a share."""

PAPER_COLUMN: dict[str, str] = {"swa": "SWA-PF", "mi": "MI", "hist": "HIST", "orb": "ORB"}
"""Which Table II column sits beside a run of each method (NCC has none)."""

TABLE_ROWS: tuple[tuple[str, str], ...] = (
    ("rmse_m", "RMSE after convergence (m)"),
    ("rmse_all_m", "RMSE all frames (m)"),
    ("median_m", "Median after convergence (m)"),
    ("recall_at_10", "Recall@10 (%)"),
    ("fitting_frame", "Converged at frame"),
    ("fitting_time_s", "Fitting time (s)"),
    ("finish_time_s", "Finish time (s)"),
    ("frames", "Frames"),
    ("median_alt_error_m", "Median altitude error (m)"),
    ("median_yaw_error_deg", "Median yaw error (deg)"),
)
"""The metrics table: ``metrics.json`` key and row title, in order."""

RUN_COLOURS = ("tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink")
GIF_MAX_FRAMES = 60


def format_value(key: str, value: float | int | None) -> str:
    """How the report prints a ``metrics.json`` value (``-`` for missing / NaN)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if key == "recall_at_10":
        return f"{100 * float(value):.2f}"
    if key in ("fitting_frame", "frames"):
        return str(int(value))
    return f"{float(value):.2f}"


# -- pictures


def plain(text: str) -> str:
    """``text`` for a matplotlib label, shown as written: every ``$`` escaped, so that a
    label, run or frame name from a user file (a price, a LaTeX fragment) never starts
    mathtext (an unbalanced one would make matplotlib raise)."""
    return text.replace("$", r"\$")


def _png(fig: Any) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buffer.getvalue()


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class MapView:
    """A crop of a route's map around its track: RGB background and pixel transform."""

    background: NDArray[np.uint8]
    route: RouteDir
    col0: int
    row0: int
    step: int

    def to_pixels(self, lon: NDArray[np.float64], lat: NDArray[np.float64]) -> tuple[Any, Any]:
        col, row = self.route.map.georef.lonlat_to_pixel(lon=lon, lat=lat)
        return (col - self.col0) / self.step, (row - self.row0) / self.step


def map_view(route: RouteDir, margin_m: float = 150.0, max_side: int = 900) -> MapView:
    """The map (RGB image when the map has one, else the coloured labels) around the route."""
    g = route.map.georef
    col, row = g.lonlat_to_pixel(lon=route.frames.lon, lat=route.frames.lat)
    margin = margin_m / g.meters_per_pixel
    c0 = int(max(0, np.min(col) - margin))
    c1 = int(min(g.width, np.max(col) + margin))
    r0 = int(max(0, np.min(row) - margin))
    r1 = int(min(g.height, np.max(row) + margin))
    step = max(1, math.ceil(max(c1 - c0, r1 - r0) / max_side))
    if route.map.image_path is not None:
        background = route.map.read_image()[r0:r1:step, c0:c1:step]
    else:
        background = colourise(route.map.read_labels()[r0:r1:step, c0:c1:step])
    return MapView(np.ascontiguousarray(background), route, c0, r0, step)


def map_figure(view: MapView, runs: Sequence[Run]) -> bytes:
    """The map with the true track and each run's estimated track."""
    plt = _pyplot()
    h, w = view.background.shape[:2]
    fig, ax = plt.subplots(figsize=(7, 7 * h / w if w >= h else 7))
    ax.imshow(view.background)
    tc, tr = view.to_pixels(view.route.frames.lon, view.route.frames.lat)
    ax.plot(tc, tr, "-", color="black", lw=2.2, label="truth (telemetry)")
    for i, run in enumerate(runs):
        ec, er = view.to_pixels(run.frames.lon, run.frames.lat)
        colour = RUN_COLOURS[i % len(RUN_COLOURS)]
        ax.plot(ec, er, "-", color=colour, lw=0.8, alpha=0.6)
        ax.scatter(ec, er, s=9, color=colour, label=f"estimate: {plain(run.label)}", zorder=3)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.01), fontsize=8, frameon=False)
    return _png(fig)


def frames_figure(route: RouteDir, run_dirs: Sequence[Path], count: int = MASK_SAMPLES) -> bytes:
    """Sampled frames beside their segmentation: the route's masks, and each run's model
    masks (``RUN/masks/<stem>.png``) where the run saved them."""
    from mafs_tools.dataset.labels import read_label_png

    plt = _pyplot()
    n = len(route.frames)
    picks = sorted(mask_sample_indices(n, count))
    columns: list[tuple[str, Any]] = [("frame", None)]
    if route.label_path(0).is_file():
        columns.append(("route mask", "route"))
    for run_dir in run_dirs:
        masks = RunLayout(run_dir).masks_dir
        if masks.is_dir():
            columns.append((f"model mask ({plain(run_dir.name)})", masks))
    fig, axes = plt.subplots(
        len(picks), len(columns), figsize=(3.2 * len(columns), 2.0 * len(picks)), squeeze=False
    )
    for r, index in enumerate(picks):
        stem = Path(route.frames.frame[index]).stem
        for c, (title, source) in enumerate(columns):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if source is None:
                ax.imshow(route.read_frame(index))
            elif source == "route":
                ax.imshow(colourise(route.read_frame_labels(index)), interpolation="nearest")
            else:
                path = Path(source) / f"{stem}.png"
                if path.is_file():
                    ax.imshow(colourise(read_label_png(path)), interpolation="nearest")
                else:
                    ax.text(0.5, 0.5, "not saved", ha="center", va="center")
            if r == 0:
                ax.set_title(title, fontsize=8)
            if c == 0:
                ax.set_ylabel(plain(stem), fontsize=8)
    return _png(fig)


def _cloud_axes(ax: Any, view: MapView, snapshots: ParticleSnapshots, i: int, run: Run) -> None:
    ax.imshow(view.background)
    lat, lon, w = snapshots.lat[i], snapshots.lon[i], snapshots.weight[i]
    ok = np.isfinite(lat)
    pc, pr = view.to_pixels(lon[ok], lat[ok])
    size = 2 + 40 * w[ok] / max(float(np.nanmax(w)), 1e-12)
    ax.scatter(pc, pr, s=size, color="tab:red", alpha=0.5, lw=0)
    k = run.frames.frame.index(snapshots.frame[i]) if snapshots.frame[i] in run.frames.frame else -1
    if run.frames.true_lat is not None and run.frames.true_lon is not None and k >= 0:
        tc, tr = view.to_pixels(run.frames.true_lon[k : k + 1], run.frames.true_lat[k : k + 1])
        ax.scatter(tc, tr, marker="+", s=120, color="black", lw=2)
    h, wd = view.background.shape[:2]
    ax.set_xlim(0, wd)
    ax.set_ylim(h, 0)
    ax.set_xticks([])
    ax.set_yticks([])


def snapshot_indices(run: Run) -> list[int]:
    """Frames to show: the first two, the convergence frame and its neighbours, the last."""
    assert run.snapshots is not None
    n = len(run.snapshots)
    value = run.metrics.get("fitting_frame")
    fit = -1 if value is None else int(value)
    wanted = [0, 1, max(fit - 1, 0), fit, n - 1] if fit >= 0 else [0, 1, n // 2, n - 1]
    return sorted({i for i in wanted if 0 <= i < n})


def particles_figure(view: MapView, run: Run) -> bytes:
    """Snapshots of the particle cloud (map-wide at the start, then converging)."""
    assert run.snapshots is not None
    plt = _pyplot()
    picks = snapshot_indices(run)
    fig, axes = plt.subplots(1, len(picks), figsize=(3.0 * len(picks), 3.2), squeeze=False)
    for ax, i in zip(axes[0], picks, strict=True):
        _cloud_axes(ax, view, run.snapshots, i, run)
        ax.set_title(f"frame {i}", fontsize=8)
    return _png(fig)


def particles_gif(view: MapView, run: Run, side_px: int = 360) -> bytes:
    """An animated GIF of the cloud, one picture per frame (at most 60, evenly spaced)."""
    from PIL import Image

    assert run.snapshots is not None
    plt = _pyplot()
    n = len(run.snapshots)
    picks = sorted({int(i) for i in np.linspace(0, n - 1, min(n, GIF_MAX_FRAMES))})
    pictures = []
    for i in picks:
        fig, ax = plt.subplots(figsize=(4, 4), dpi=side_px / 4)
        _cloud_axes(ax, view, run.snapshots, i, run)
        ax.set_title(f"{plain(run.label)}: frame {i}", fontsize=8)
        fig.tight_layout()
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        plt.close(fig)
        pictures.append(Image.fromarray(rgba[..., :3]).quantize(colors=128))
    buffer = io.BytesIO()
    pictures[0].save(
        buffer, format="GIF", save_all=True, append_images=pictures[1:], duration=250, loop=0
    )
    return buffer.getvalue()


def error_figure(runs: Sequence[Run]) -> bytes:
    """Horizontal error (solid) and cluster spread (dashed) over flight time, every run
    (:func:`localization.plots.draw_errors`, as each run's ``error.png``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    series = [
        ErrorSeries(
            run.frames.time_s,
            run.frames.error_m,
            run.frames.spread_m,
            label=plain(run.label),
            colour=RUN_COLOURS[i % len(RUN_COLOURS)],
        )
        for i, run in enumerate(runs)
    ]
    draw_errors(ax, series)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _png(fig)


def training_figure(logs: Sequence[TrainingLog]) -> bytes:
    """Training loss and validation mIoU per epoch, each training run (NaN: a gap)."""
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.4))
    for log in logs:
        left.plot(log.epoch, log.train_loss, marker="o", label=plain(log.name))
        if log.validation:
            right.plot(*zip(*log.validation, strict=True), marker="o", label=plain(log.name))
    left.set_title("training loss", fontsize=9)
    right.set_title("validation mIoU", fontsize=9)
    for ax in (left, right):
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _png(fig)


def confusion_figure(log: TrainingLog) -> bytes:
    """The exported model's validation confusion matrix, each row (true class) as shares
    of its pixels, with the IoU per class and the mIoU in the labels."""
    from mafs_tools.classes import SemanticClass

    if log.exported is None:
        raise ValueError(f"{log.path}: no exported validation to draw")
    plt = _pyplot()
    matrix = np.asarray(log.exported.confusion_matrix, dtype=np.float64)
    rows = matrix.sum(axis=1, keepdims=True)
    shares = np.divide(matrix, rows, out=np.zeros_like(matrix), where=rows > 0)
    names = [SemanticClass(c).name.lower() for c in range(len(matrix))]
    ious = [f"{iou:.2f}" if iou is not None else "-" for iou in log.exported.class_iou]
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    image = ax.imshow(shares, cmap="Blues", vmin=0.0, vmax=1.0)
    for (i, j), share in np.ndenumerate(shares):
        if rows[i, 0] > 0:
            colour = "white" if share > 0.6 else "black"
            ax.text(j, i, f"{share:.2f}", ha="center", va="center", fontsize=7, color=colour)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), [f"{n} ({i})" for n, i in zip(names, ious, strict=True)],
                  fontsize=8)  # fmt: skip
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class (IoU)")
    epoch = f", epoch {log.exported.epoch}" if log.exported.epoch is not None else ""
    ax.set_title(f"{plain(log.name)}: validation mIoU {log.exported.miou:.3f}{epoch}", fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.046, label="share of the true class's pixels")
    return _png(fig)


# -- page


def _img(data: bytes, mime: str, alt: str) -> str:
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:{mime};base64,{encoded}">'


def metrics_table(runs: Sequence[Run]) -> str:
    """Runs side by side, then the paper's Table II column of each run's method."""
    paper = [
        c for c in dict.fromkeys(PAPER_COLUMN.get(str(r.metrics.method), "") for r in runs) if c
    ]
    head = "".join(
        f"<th>{html.escape(r.label)}<br><small>{html.escape(r.path.name)}</small></th>"
        for r in runs
    )
    head += "".join(f'<th class="paper">paper: {html.escape(c)}</th>' for c in paper)
    lines = [f"<table><tr><th>metric</th>{head}</tr>"]
    for key, title in TABLE_ROWS:
        cells = "".join(
            f'<td data-run="{i}" data-key="{key}">{format_value(key, r.metrics.get(key))}</td>'
            for i, r in enumerate(runs)
        )
        for column in paper:
            value = PAPER_TABLE_II[column].get(key)
            cells += f'<td class="paper" data-paper="{column}" data-key="{key}">{format_value(key, value)}</td>'
        lines.append(f"<tr><th>{html.escape(title)}</th>{cells}</tr>")
    lines.append("</table>")
    return "\n".join(lines)  # fmt: skip


def paper_table() -> str:
    """The paper's whole Table II, for reference."""
    columns = list(PAPER_TABLE_II)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    rows = []
    for key, title in TABLE_ROWS:
        if key not in PAPER_TABLE_II["SWA-PF"]:
            continue
        cells = "".join(
            f'<td class="paper" data-paper="{c}" data-key="{key}">'
            f"{format_value(key, PAPER_TABLE_II[c].get(key))}</td>"
            for c in columns
        )
        rows.append(f"<tr><th>{html.escape(title)}</th>{cells}</tr>")
    return f"<table><tr><th>metric</th>{head}</tr>{''.join(rows)}</table>"


STYLE = """
body { font-family: sans-serif; max-width: 1150px; margin: 1em auto; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th { background: #f2f2f2; } td.paper, th.paper { background: #fff8e0; }
img { max-width: 100%; } .note { color: #777; font-size: 0.85em; }
.warning { color: #a00; font-weight: bold; }
"""


@dataclass(frozen=True)
class ReportInputs:
    """Everything one report shows, read and validated before anything is drawn."""

    runs: tuple[Run, ...]
    logs: tuple[TrainingLog, ...] = ()

    def files_and_folders(self) -> tuple[list[Path], list[Path]]:
        """Every file and folder the report reads (runs, their routes, training logs)."""
        files = [log.path for log in self.logs]
        files += [log.card for log in self.logs if log.card is not None]
        folders: list[Path] = []
        for run in self.runs:
            run_files, run_folders = run.inputs()
            files += run_files
            folders += run_folders
        return files, folders


def read_report_inputs(
    run_dirs: Sequence[Path], training_dirs: Sequence[Path] = ()
) -> ReportInputs:
    """Read every run folder and ``mafs train`` folder (``log.csv``) once."""
    if not run_dirs:
        raise DatasetError("no run directories given")
    runs = tuple(read_run(Path(p)) for p in run_dirs)
    logs = tuple(read_training_log(Path(p) / TRAINING_LOG) for p in training_dirs)
    return ReportInputs(runs, logs)


def check_report_output(out: Path, inputs: ReportInputs) -> None:
    """Refuse an ``out`` that is a file the report reads or lies in a folder it reads
    (a route's ``map/`` or ``route/``, a run's ``masks/``): a report never replaces its
    input."""
    files, folders = inputs.files_and_folders()
    check_not_inputs([out], files)
    check_output_apart(out, folders)


def _route_sections(route: RouteDir, route_runs: Sequence[Run]) -> list[str]:
    view = map_view(route)
    name = html.escape(route.root.name)
    parts = [f"<h2>Route {name}: the map with the estimated and true tracks</h2>"]
    parts.append(_img(map_figure(view, route_runs), "image/png", f"map of {name}"))
    parts.append(f"<h2>Route {name}: frames beside their segmentation</h2>")
    parts.append(_img(frames_figure(route, [r.path for r in route_runs]), "image/png", "frames"))
    wide = map_view(route, margin_m=500.0, max_side=700)
    for run in route_runs:
        if run.snapshots is None or len(run.snapshots) == 0:
            continue
        label = html.escape(run.label)
        parts.append(f"<h2>{label}: the particle cloud converging</h2>")
        parts.append(
            "<p>Red: a sample of the particles (size: weight); black cross: the true position.</p>"
        )
        parts.append(_img(particles_figure(wide, run), "image/png", f"particles {label}"))
        parts.append(_img(particles_gif(wide, run), "image/gif", f"animation {label}"))
    return parts


def build_report(inputs: ReportInputs, title: str = "mafs report") -> str:
    """The HTML page of the runs (``mafs localize`` outputs) and training logs of
    ``inputs``."""
    runs = inputs.runs
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<h2>Metrics</h2>",
        "<p>Errors are horizontal distances to the telemetry, scored after the run. "
        "<em>After convergence</em>: from the first converged frame on, as in the paper; "
        "<em>all frames</em>: the whole flight. Times are wall-clock seconds on the machine "
        "that ran it; the paper's times are on its authors' GPU, over the real MAFS-10 "
        "flights (200 m).</p>",
        metrics_table(runs),
    ]
    for run in runs:
        if run.frames.positions == 0:
            parts.append(
                f'<p class="warning">{html.escape(run.label)} ({html.escape(str(run.path))}): '
                "no estimated positions; the run never produced an estimate.</p>"
            )
    by_route: dict[str, list[Run]] = {}
    for run in runs:
        if run.route is not None:
            by_route.setdefault(str(run.route.root.resolve()), []).append(run)
    for route_runs in by_route.values():
        route = route_runs[0].route
        if route is not None:
            parts += _route_sections(route, route_runs)
    parts.append("<h2>Error and cluster spread over time</h2>")
    parts.append(_img(error_figure(runs), "image/png", "error over time"))
    if inputs.logs:
        parts.append("<h2>Training curves</h2>")
        parts.append(_img(training_figure(inputs.logs), "image/png", "training curves"))
        for log in inputs.logs:
            if log.exported is not None:
                parts.append(
                    f"<h3>{html.escape(log.name)}: the exported model's validation</h3>"
                    f"<p>From {html.escape(str(log.card))}: the best epoch's confusion matrix "
                    "(what <code>mafs localize --model</code> weighs the classes by).</p>"
                )
                parts.append(_img(confusion_figure(log), "image/png", "confusion matrix"))
    parts.append("<h2>The paper's Table II (MAFS-10, 200 m)</h2>")
    parts.append(paper_table())
    notes = [f"{r.path}: {n}" for r in runs for n in r.notes]
    if notes:
        items = "".join(f"<li>{html.escape(n)}</li>" for n in notes)
        parts.append(f'<h2>Notes</h2><ul class="note">{items}</ul>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    out: Path,
    run_dirs: Sequence[Path],
    training_dirs: Sequence[Path] = (),
    title: str = "mafs report",
) -> ReportInputs:
    """Read the runs and training logs, refuse an ``out`` that is one of the report's
    inputs (:func:`check_report_output`), then write the page atomically to ``out``.
    Returns what was read (its notes say what the page lacks)."""
    inputs = read_report_inputs(run_dirs, training_dirs)
    check_report_output(out, inputs)
    atomic_write_text(out, build_report(inputs, title))
    return inputs
