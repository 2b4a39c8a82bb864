"""Runs -> the paper's Table II: ``runs.csv``, ``table.csv``, ``table.md`` and a section of
``docs/benchmarks.md``.

Per method, the mean over runs of fitting time, finish time, RMSE, Recall@10 and median
error, in the layout of the paper's Table II, plus convergence statistics, the worst run's
Recall@10 and the share of false-lock frames (declared converged, over 50 m off).
"""

from __future__ import annotations

import csv
import io
import math
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from mafs_tools import __version__
from mafs_tools.benchsuite.figures import quality_figure
from mafs_tools.benchsuite.suites import Suite
from mafs_tools.dataset.atomic import atomic_write_bytes, atomic_write_text
from mafs_tools.errors import InputError


@dataclass(frozen=True)
class Run:
    """One localised flight: a row of ``runs.csv`` (metres, seconds, degrees)."""

    suite: str
    method: str
    seed: int
    """The route seed (which simulated flight)."""
    filter_seed: int
    frames: int
    fitting_frame: int
    fitting_time_s: float
    finish_time_s: float
    rmse_m: float
    median_m: float
    recall_at_10: float
    median_alt_error_m: float
    median_yaw_error_deg: float
    reconverge_frames: int
    """Kidnap suite: frames from the jump to the first converged estimate within 10 m
    (-1: never; 0 for other suites)."""
    false_lock_frames: int = 0
    """Frames declared converged whose horizontal error is over ``FALSE_LOCK_M``."""
    segmenter_error: float = 1.0
    """The scale of the preset's segmenter knobs the route's masks were made at (1: the
    preset as it is; a quality sweep's level)."""
    semantic_weights: str = "fixed"
    """SWA's class weights: ``measured`` (from the level's validation flight) or the
    hand-set ``fixed`` ones."""
    mask_miou: float = math.nan
    """mIoU of the masks SWA ran on against the route's true views (the simulator's: its
    ``simulation.json``; a model's: scored after the run)."""
    masks: str = "simulator"
    """SWA's masks: the route's (``simulator``), or the suite's model's (``model``: its
    argmax, ``model-soft``: its class probabilities)."""
    model_val_miou: float = math.nan
    """The model's validation mIoU (its card's; NaN for runs without a model)."""


FALSE_LOCK_M = 50.0
K = TypeVar("K")


ROWS = (
    ("Fitting time (s)", "fitting_time_s", 1.0),
    ("Finish time (s)", "finish_time_s", 1.0),
    ("RMSE (m)", "rmse_m", 1.0),
    ("Recall@10 (%)", "recall_at_10", 100.0),
    ("Median (m)", "median_m", 1.0),
)


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarise(runs: list[Run]) -> dict[str, dict[str, float]]:
    """Per method: mean over seeds of each Table II row, plus convergence statistics."""
    methods = dict.fromkeys(r.method for r in runs)
    return {method: _summary([r for r in runs if r.method == method]) for method in methods}


LevelKey = tuple[float, str, str]
"""A quality sweep's group of runs: (segmenter error, SWA's weighting, method)."""


def _level_key(run: Run) -> LevelKey:
    return (run.segmenter_error, run.semantic_weights, run.method)


def summarise_levels(runs: list[Run]) -> dict[LevelKey, dict[str, float]]:
    """Per segmenter error level, weighting and method, in the runs' order: the
    :func:`summarise` row, plus ``mask_miou``, the mean over its runs of their routes'
    measured mask mIoU."""
    return _summarise_groups(runs, _level_key)


MasksKey = tuple[str, str, str]
"""A model suite's group of runs: (SWA's masks, SWA's weighting, method)."""


def _masks_key(run: Run) -> MasksKey:
    return (run.masks, run.semantic_weights, run.method)


def summarise_masks(runs: list[Run]) -> dict[MasksKey, dict[str, float]]:
    """Per masks, weighting and method of a model suite, in the runs' order: the
    :func:`summarise` row, plus ``mask_miou`` (the mean over its runs of their masks'
    mIoU on the test flights) and ``model_val_miou`` (the model's validation mIoU)."""
    return _summarise_groups(runs, _masks_key)


def _summarise_groups(runs: list[Run], group: Callable[[Run], K]) -> dict[K, dict[str, float]]:
    table: dict[K, dict[str, float]] = {}
    for key in dict.fromkeys(group(r) for r in runs):
        mine = [r for r in runs if group(r) == key]
        table[key] = {
            "mask_miou": _mean([r.mask_miou for r in mine]),
            "model_val_miou": _mean([r.model_val_miou for r in mine]),
            **_summary(mine),
        }
    return table


def _summary(mine: list[Run]) -> dict[str, float]:
    """The summary row of one (non-empty) group of runs (see :func:`summarise`)."""
    row = {key: _mean([getattr(r, key) * scale for r in mine]) for _, key, scale in ROWS}
    converged = [r.fitting_frame for r in mine if r.fitting_frame >= 0]
    row["converged_runs"] = len(converged) / len(mine)
    row["converged_within_10_frames"] = float(np.mean([0 <= r.fitting_frame < 10 for r in mine]))
    row["median_fitting_frame"] = float(np.median(converged)) if converged else float("nan")
    row["median_alt_error_m"] = float(np.median([r.median_alt_error_m for r in mine]))
    row["median_yaw_error_deg"] = float(np.median([r.median_yaw_error_deg for r in mine]))
    row["worst_rmse_m"] = float(np.max([r.rmse_m for r in mine]))
    back = [r.reconverge_frames for r in mine]
    row["reconverged_within_15_frames"] = float(np.mean([0 <= b <= 15 for b in back]))
    row["worst_recall_at_10"] = float(np.min([r.recall_at_10 for r in mine]))
    row["false_lock_share"] = sum(r.false_lock_frames for r in mine) / max(
        1, sum(r.frames for r in mine)
    )
    row["runs"] = float(len(mine))
    return row


def _fmt(value: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def is_sweep(suite: Suite) -> bool:
    """Whether ``suite`` sweeps mask quality or SWA's weighting (a table row per level,
    weighting and method, and a figure) rather than comparing methods (Table II)."""
    return bool(suite.segmenter_errors or suite.weightings)


def _grid_line(runs: list[Run]) -> str:
    """``N seeds`` or ``N route seeds x K filter seeds`` of one group's runs."""
    routes = len({r.seed for r in runs})
    per_route = len(runs) // max(routes, 1)
    return (
        f"{routes} seeds" if per_route == 1 else f"{routes} route seeds x {per_route} filter seeds"
    )


SWEEP_COLUMNS = (
    ("Recall@10 (%)", "recall_at_10", 1.0),
    ("worst-run Recall@10 (%)", "worst_recall_at_10", 100.0),
    ("median (m)", "median_m", 1.0),
    ("RMSE (m)", "rmse_m", 1.0),
    ("false-lock frames (%)", "false_lock_share", 100.0),
    ("converged runs (%)", "converged_runs", 100.0),
    ("median fitting frame", "median_fitting_frame", 1.0),
)
"""The columns of a quality sweep's table after the level, mIoU and weights (label,
summary key, scale)."""


def sweep_table(suite: Suite, runs: list[Run], figure: str | None = None) -> str:
    """The Markdown of a quality sweep: one row per segmenter error level x weighting x
    method, with the masks' measured mIoU; ``figure``: a picture to link below it."""
    summary = summarise_levels(runs)
    out = io.StringIO()
    out.write(f"### `{suite.name}`: {suite.description}\n\n")
    first = next(iter(summary))
    grid = _grid_line([r for r in runs if _level_key(r) == first])
    out.write(
        f"{grid} per level and weighting; means over runs (errors after convergence; a run "
        "that never converged counts 0 % Recall@10). *Mask mIoU*: measured, the mean over "
        "the level's routes of their masks against their true views.\n\n"
    )
    labels = " | ".join(label for label, _, _ in SWEEP_COLUMNS)
    out.write(f"| segmenter error | mask mIoU | weights | {labels} |\n")
    out.write("|---|---|---|" + "---|" * len(SWEEP_COLUMNS) + "\n")
    for (error, weighting, method), row in summary.items():
        who = weighting if method == "swa" else method.upper()
        cells = " | ".join(_fmt(row[key] * scale) for _, key, scale in SWEEP_COLUMNS)
        out.write(f"| {error:g} | {_fmt(row['mask_miou'], 3)} | {who} | {cells} |\n")
    if figure is not None:
        alt = "Recall@10, false-lock frames and converged runs against the masks' mIoU"
        out.write(f"\n![{alt}]({figure})\n")
    return out.getvalue()


def model_table(suite: Suite, runs: list[Run]) -> str:
    """The Markdown of a model suite: one row per masks x weighting x method, with the
    masks' mIoU on the test flights; the model's validation mIoU above it."""
    summary = summarise_masks(runs)
    out = io.StringIO()
    out.write(f"### `{suite.name}`: {suite.description}\n\n")
    first = next(iter(summary))
    grid = _grid_line([r for r in runs if _masks_key(r) == first])
    val = _mean([r.model_val_miou for r in runs])
    t = suite.training
    out.write(
        f"{grid} per row; means over runs (errors after convergence; a run that never "
        "converged counts 0 % Recall@10). The model: SegFormer-B0, the CPU recipe "
        f"(`mafs train segformer --recipe cpu`) on {t.flights} simulated training flights "
        f"of {t.length_m:g} m at {t.rate_hz:g} Hz (their true views), validated on one of "
        f"{t.validation_length_m:g} m: **val mIoU {_fmt(val, 3)}**. *Mask mIoU*: the masks "
        "SWA ran on against the test flights' true views (scored after the runs); a model's "
        "runs weigh SWA's classes by its model card's confusion matrix (*measured*).\n\n"
    )
    labels = " | ".join(label for label, _, _ in SWEEP_COLUMNS)
    out.write(f"| masks | mask mIoU | weights | {labels} |\n")
    out.write("|---|---|---|" + "---|" * len(SWEEP_COLUMNS) + "\n")
    for (masks, weighting, method), row in summary.items():
        who = weighting if method == "swa" else method.upper()
        cells = " | ".join(_fmt(row[key] * scale) for _, key, scale in SWEEP_COLUMNS)
        out.write(f"| {masks} | {_fmt(row['mask_miou'], 3)} | {who} | {cells} |\n")
    return out.getvalue()


def markdown_table(suite: Suite, runs: list[Run]) -> str:
    """Table II of ``suite`` (one column per method) in Markdown."""
    summary = summarise(runs)
    methods = list(summary)
    out = io.StringIO()
    out.write(f"### `{suite.name}`: {suite.description}\n\n")
    grid = _grid_line([r for r in runs if r.method == methods[0]])
    out.write(f"{grid}; means over runs (errors after convergence).\n\n")
    out.write(
        "| | " + " | ".join(m.upper() if m != "swa" else "**SWA-PF**" for m in methods) + " |\n"
    )
    out.write("|---|" + "---|" * len(methods) + "\n")
    for label, key, _ in ROWS:
        out.write(f"| {label} | " + " | ".join(_fmt(summary[m][key]) for m in methods) + " |\n")
    extra = (
        ("Worst-run Recall@10 (%)", "worst_recall_at_10", 100.0),
        ("False-lock frames (%)", "false_lock_share", 100.0),
        ("Converged runs (%)", "converged_runs", 100.0),
        ("Converged within 10 frames (%)", "converged_within_10_frames", 100.0),
        ("Median fitting frame", "median_fitting_frame", 1.0),
        ("Worst-seed RMSE (m)", "worst_rmse_m", 1.0),
        ("Median altitude error (m)", "median_alt_error_m", 1.0),
        ("Median yaw error (deg)", "median_yaw_error_deg", 1.0),
    )
    for label, key, scale in extra:
        out.write(
            f"| {label} | " + " | ".join(_fmt(summary[m][key] * scale) for m in methods) + " |\n"
        )
    if suite.kidnap_frame is not None:
        out.write(
            "| Re-converged within 15 frames (%) | "
            + " | ".join(_fmt(summary[m]["reconverged_within_15_frames"] * 100) for m in methods)
            + " |\n"
        )
    return out.getvalue()


def runs_csv(runs: list[Run]) -> str:
    out = io.StringIO()
    fields = list(Run.__dataclass_fields__)
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(fields)
    for r in runs:
        writer.writerow([getattr(r, f) for f in fields])
    return out.getvalue()


def table_csv(suite: Suite, runs: list[Run]) -> str:
    """The summary rows: per method, or for a sweep per level, weighting and method."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    if suite.masks:
        groups = summarise_masks(runs)
        keys = list(next(iter(groups.values())))
        writer.writerow(["masks", "semantic_weights", "method", *keys])
        for masks_key, row in groups.items():
            writer.writerow([*masks_key, *(row[k] for k in keys)])
        return out.getvalue()
    if is_sweep(suite):
        levels = summarise_levels(runs)
        keys = list(next(iter(levels.values())))
        writer.writerow(["segmenter_error", "semantic_weights", "method", *keys])
        for group, row in levels.items():
            writer.writerow([*group, *(row[k] for k in keys)])
        return out.getvalue()
    summary = summarise(runs)
    keys = list(next(iter(summary.values())))
    writer.writerow(["method", *keys])
    for method, row in summary.items():
        writer.writerow([method, *(row[k] for k in keys)])
    return out.getvalue()


def machine_line() -> str:
    import torch

    try:
        commit = subprocess.run(
            ["git", "-C", str(Path(__file__).parent), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):  # an installed package: no repository
        commit = "unknown"
    cpu = platform.processor() or platform.machine()
    return (
        f"mafs {__version__}, commit {commit}, {time.strftime('%Y-%m-%d')}, {cpu}, {torch.get_num_threads()} "
        f"torch threads, Python {platform.python_version()}, torch {torch.__version__}"
    )


FIGURE_FILE = "quality.png"
"""A sweep's figure in its results folder; beside a ``--doc`` it is
``figures/SUITE.png``."""


def write_results(out: Path, suite: Suite, runs: list[Run], doc: Path | None = None) -> str:
    """Write ``runs.csv``, ``table.csv`` and ``table.md`` under ``out`` (and a sweep's
    ``quality.png``); with ``doc``, regenerate the suite's section of that Markdown file
    (a sweep's figure goes to ``figures/SUITE.png`` beside it). Returns the Markdown."""
    line = f"\n_{machine_line()}_\n"
    figure = None
    if suite.masks:
        markdown = model_table(suite, runs) + line
    elif is_sweep(suite):
        figure = quality_figure(f"mafs bench {suite.name}", summarise_levels(runs))
        atomic_write_bytes(out / FIGURE_FILE, figure)
        markdown = sweep_table(suite, runs, FIGURE_FILE) + line
    else:
        markdown = markdown_table(suite, runs) + line
    atomic_write_text(out / "runs.csv", runs_csv(runs))
    atomic_write_text(out / "table.csv", table_csv(suite, runs))
    atomic_write_text(out / "table.md", markdown)
    if doc is not None:
        text = markdown
        if figure is not None:
            link = f"figures/{suite.name}.png"
            atomic_write_bytes(doc.parent / link, figure)
            text = sweep_table(suite, runs, link) + line
        update_document(doc, suite, text)
    return markdown


def check_document(path: Path, suite: Suite) -> str:
    """The text of ``path`` (or the header of a new one) when the suite's markers are
    usable: none, or one begin marker followed by one end marker. Anything else would
    make regeneration delete the user's text, so it is refused."""
    begin, end = f"<!-- bench:{suite.name}:begin -->", f"<!-- bench:{suite.name}:end -->"
    text = path.read_text(encoding="utf-8") if path.is_file() else _DOC_HEADER
    counts = (text.count(begin), text.count(end))
    if counts != (0, 0) and (counts != (1, 1) or text.index(begin) > text.index(end)):
        raise InputError(
            f"{path}: the markers of suite {suite.name} are unbalanced ({counts[0]} '{begin}', "
            f"{counts[1]} '{end}'); it needs one begin marker followed by one end marker, "
            "or none: fix the file, nothing was written"
        )
    return text


def update_document(path: Path, suite: Suite, markdown: str) -> None:
    """Replace (or add) the suite's section of ``docs/benchmarks.md``."""
    begin, end = f"<!-- bench:{suite.name}:begin -->", f"<!-- bench:{suite.name}:end -->"
    text = check_document(path, suite)
    block = f"{begin}\n{markdown}{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    atomic_write_text(path, text)


_DOC_HEADER = """# Benchmarks

Produced by `mafs bench SUITE --doc docs/benchmarks.md` (each section between its
markers is regenerated in place). Maps: `mafs osm --zoom 18 --image` on the bundled
Helsinki extract (0.30 m/px), or for the `repetitive` suites a generated 1.2 km suburb
of near-identical houses (`mafs_tools/simulate/town.py`); flights: `mafs simulate` (4 km at 10 m/s, a frame every
50 m as in MAFS-10, 480 x 270 px frames of a Mavic 3E wide camera); errors are horizontal,
in metres, from the first converged frame on; fitting and finish times are processing
(wall-clock) seconds on this 2-core machine, as in the paper's Table II. Each suite
simulates its own routes per seed, so suites are not run on the same flights.

Reading the tables:
- *Converged* is the filter's own flag (one tight DBSCAN cluster holding most of the mass
  and no rival cluster holding 5 % or more, for three frames at the places the odometry
  predicts, with the view consistent with it): it never looks at the truth.
- Each route seed is localised with several filter seeds; *worst-run Recall@10* is the
  lowest over all runs, *false-lock frames* the share of all frames declared converged
  while over 50 m from the truth.
- The RGB baselines run against a **stand-in satellite image**: `mafs osm --image`
  renders the map with the same class palette as the simulated frames (different fine
  texture and colour balance on the flight day, but no shadows, sun angle, seasons or
  sensor differences). That is far kinder to NCC, MI and ORB than real satellite-vs-UAV
  imagery, where the paper measured them failing (RMSE 14-63 m); treat their figures
  here as an upper bound.
- The suites ran while other work shared the 2 cores, so times are pessimistic;
  `benchmarks/` measures speed on a quiet machine.
"""
