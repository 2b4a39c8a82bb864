"""What ``mafs report`` reads, each file parsed once at the edge into a validated object.

A ``mafs localize`` output folder (:func:`read_run`): ``metrics.json``
(:class:`RunMetrics`), ``trajectory.csv`` and ``scored.csv`` (:class:`RunFrames`),
``particles.npz`` (:mod:`localization.snapshots`), ``masks/`` and the route named in
``metrics.json``; a ``mafs train`` folder's ``log.csv`` (:class:`TrainingLog`). A value of
the wrong type, a missing column, a file that is not UTF-8 or not JSON is a one-line
:class:`~mafs_tools.errors.DatasetError` naming the file (and line, column or key). A
quantity that may be undefined (an estimate before there is one, a metric of a run that
never converged, a diverged loss) may be NaN or null; one that must exist (a frame's
time, an epoch) may not. :meth:`Run.inputs` lists every file and folder read, so that
the report is never written onto one of them.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization.metrics import METRIC_FIELDS
from localization.snapshots import ParticleSnapshots, read_snapshots
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.layout import SNAPSHOT_FILE, TRAJECTORY_CSV, RunLayout
from mafs_tools.dataset.manifest import MANIFEST_NAME
from mafs_tools.errors import DatasetError, MissingFileError
from mafs_tools.modelcard import Validation, read_model_card

INTEGER_METRICS = ("frames", "fitting_frame")
"""Metrics that count frames; every other ``metrics.json`` metric is a real number."""


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def read_json_text(path: Path, what: str) -> Any:
    """The JSON value of ``path`` (``what`` names it when missing): UTF-8, ``NaN`` read as
    undefined (older ``mafs localize`` wrote it for a metric of a run that never
    converged), ``Infinity`` refused."""
    if not path.is_file():
        raise MissingFileError(path, what)
    try:
        text = path.read_bytes().decode("utf-8")
        return json.loads(
            text,
            parse_constant=lambda c: math.nan if c == "NaN" else _reject_constant(c),
        )
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except ValueError as exc:  # json.JSONDecodeError is a ValueError
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None


def _metric(path: Path, key: str, value: Any) -> float | int | None:
    """A metric: None when undefined (null, absent, NaN), else a finite number (a whole
    number for :data:`INTEGER_METRICS`)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isinf(value):
        raise DatasetError(f"{path}: {key} must be a finite number or null, got {value!r}")
    if key in INTEGER_METRICS:
        if not float(value).is_integer() or value < (-1 if key == "fitting_frame" else 0):
            raise DatasetError(f"{path}: {key} must be a whole number of frames, got {value!r}")
        return int(value)
    return float(value)


@dataclass(frozen=True)
class RunMetrics:
    """``metrics.json`` of a run: each metric of :data:`~localization.metrics.METRIC_FIELDS`
    (None: undefined), and the run's ``label``, ``method`` and ``route`` (None: absent)."""

    values: dict[str, float | int | None]
    label: str | None = None
    method: str | None = None
    route: str | None = None

    def get(self, key: str) -> float | int | None:
        return self.values.get(key)


def read_metrics(path: Path) -> RunMetrics:
    """Parse and validate a run's ``metrics.json``."""
    obj = read_json_text(path, "mafs localize metrics (is this a localize --out?)")
    if not isinstance(obj, dict) or "rmse_m" not in obj:
        raise DatasetError(f"{path}: no rmse_m; not a mafs localize metrics.json")
    values = {key: _metric(path, key, obj.get(key)) for key in METRIC_FIELDS}
    texts: dict[str, str | None] = {}
    for key in ("label", "method", "route"):
        value = obj.get(key)
        if value is not None and not isinstance(value, str):
            raise DatasetError(f"{path}: {key} must be a string, got {value!r}")
        texts[key] = value
    return RunMetrics(values, **texts)


def read_csv_rows(path: Path, columns: tuple[str, ...], what: str) -> list[dict[str, str]]:
    """The rows of a UTF-8 CSV file with at least ``columns``; at least one row."""
    if not path.is_file():
        raise MissingFileError(path, what)
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            rows = list(reader)
            header = reader.fieldnames or []
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise DatasetError(f"{path}: not a CSV file ({exc})") from None
    missing = [c for c in columns if c not in header]
    if missing:
        has = ", ".join(h if h.isprintable() else repr(h) for h in header) or "no header"
        raise DatasetError(f"{path}: no column {', '.join(missing)} (has {has}); not a {what}")
    if not rows:
        raise DatasetError(f"{path}: no rows")
    return rows


def _numbers(
    rows: list[dict[str, str]], name: str, path: Path, finite: bool = True
) -> NDArray[np.float64]:
    """Column ``name`` as float64; ``finite=False`` lets NaN (an undefined value) through."""
    values = np.empty(len(rows), dtype=np.float64)
    for line, row in enumerate(rows, start=2):
        text = row.get(name) or ""
        try:
            values[line - 2] = float(text)
        except ValueError:
            raise DatasetError(f"{path}:{line}: {name} {text!r} is not a number") from None
        if math.isinf(values[line - 2]) or (finite and math.isnan(values[line - 2])):
            raise DatasetError(f"{path}:{line}: {name} must be a finite number, got {text!r}")
    return values


@dataclass(frozen=True)
class RunFrames:
    """Per-frame columns of ``trajectory.csv`` (estimate) and ``scored.csv`` (when there).

    ``lat`` / ``lon``: (F,) degrees, NaN where the frame has no estimate; ``time_s``: (F,)
    flight seconds; ``spread_m``: (F,) metres (NaN: undefined); ``error_m``: (F,) metres
    to the truth, ``true_lat`` / ``true_lon`` (F,) degrees, from ``scored.csv``."""

    frame: tuple[str, ...]
    time_s: NDArray[np.float64]
    lat: NDArray[np.float64]
    lon: NDArray[np.float64]
    spread_m: NDArray[np.float64]
    converged: NDArray[np.bool_]
    error_m: NDArray[np.float64] | None = None
    true_lat: NDArray[np.float64] | None = None
    true_lon: NDArray[np.float64] | None = None

    @property
    def positions(self) -> int:
        """How many frames have an estimated position."""
        return int(np.count_nonzero(np.isfinite(self.lat) & np.isfinite(self.lon)))


def _coordinates(
    rows: list[dict[str, str]], path: Path, lat: str, lon: str, finite: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two coordinate columns, degrees; a row where either is NaN has no position (both
    NaN), a coordinate off the globe is an error."""
    lats, lons = _numbers(rows, lat, path, finite), _numbers(rows, lon, path, finite)
    with np.errstate(invalid="ignore"):
        off = (np.abs(lats) > 90) | (np.abs(lons) > 180)
    if off.any():
        line = int(np.flatnonzero(off)[0]) + 2
        raise DatasetError(f"{path}:{line}: {lat}, {lon} is not a position on the globe")
    missing = np.isnan(lats) | np.isnan(lons)
    lats[missing] = lons[missing] = np.nan
    return lats, lons


def read_run_frames(run_dir: Path) -> RunFrames:
    """``trajectory.csv`` of a run, with ``scored.csv`` when there (same frames)."""
    layout = RunLayout(run_dir)
    path = layout.trajectory_csv
    columns = ("frame", "time_s", "lat", "lon", "spread_m", "converged")
    rows = read_csv_rows(path, columns, "mafs localize trajectory.csv")
    lat, lon = _coordinates(rows, path, "lat", "lon", finite=False)
    converged = _numbers(rows, "converged", path)
    if not np.isin(converged, (0, 1)).all():
        raise DatasetError(f"{path}: converged must be 0 or 1")
    frames = tuple(r["frame"] for r in rows)
    spread = _numbers(rows, "spread_m", path, finite=False)
    estimate = RunFrames(frames, _numbers(rows, "time_s", path), lat, lon, spread, converged > 0)
    scored_path = layout.scored_csv
    if not scored_path.is_file():
        return estimate
    scored = read_csv_rows(
        scored_path, ("frame", "error_m", "true_lat", "true_lon"), "mafs localize scored.csv"
    )
    if [r["frame"] for r in scored] != list(frames):
        raise DatasetError(f"{scored_path}: frames differ from {path}")
    true_lat, true_lon = _coordinates(scored, scored_path, "true_lat", "true_lon", finite=True)
    error = _numbers(scored, "error_m", scored_path, finite=False)
    return RunFrames(
        frames, estimate.time_s, lat, lon, spread, estimate.converged, error, true_lat, true_lon
    )


@dataclass(frozen=True)
class TrainingLog:
    """A ``mafs train`` ``log.csv``: (E,) epochs, training loss (NaN: diverged) and the
    (epoch, validation mIoU) pairs of the epochs that validated."""

    name: str
    path: Path
    epoch: NDArray[np.int64]
    train_loss: NDArray[np.float64]
    validation: tuple[tuple[int, float], ...]
    exported: Validation | None = None
    """The best epoch's validation (confusion matrix, IoU per class) from the model card
    that ``mafs export`` wrote beside the run's ``best.pt`` (:data:`EXPORTED_CARDS`);
    None when the run was not exported."""
    card: Path | None = None
    """That card's path."""


EXPORTED_CARDS = ("best.onnx.json", "best.torchscript.pt.json")
"""The model cards ``mafs export RUN/best.pt`` writes beside the checkpoint, in the order
the report looks for them."""


def exported_validation(run_dir: Path) -> tuple[Validation | None, Path | None]:
    """The validation of the first model card of :data:`EXPORTED_CARDS` in ``run_dir``
    that carries one, and its path; (None, None) without one."""
    for name in EXPORTED_CARDS:
        card = run_dir / name
        if card.is_file():
            validation = read_model_card(card.with_name(card.name.removesuffix(".json"))).validation
            if validation is not None:
                return validation, card
    return None, None


def read_training_log(path: Path) -> TrainingLog:
    """Parse and validate a ``mafs train`` ``log.csv`` (and the validation of the run's
    exported model card, when there is one)."""
    rows = read_csv_rows(path, ("epoch", "train_loss"), "mafs train log.csv")
    epochs = _numbers(rows, "epoch", path)
    if not all(e.is_integer() and e >= 0 for e in epochs):
        raise DatasetError(f"{path}: epoch must be a whole number >= 0")
    loss = _numbers(rows, "train_loss", path, finite=False)
    validated = [(i, r) for i, r in enumerate(rows) if (r.get("val_miou") or "").strip()]
    miou = _numbers([r for _, r in validated], "val_miou", path, finite=False)
    if np.any(miou < 0) or np.any(miou > 1):
        raise DatasetError(f"{path}: val_miou must be a share in 0..1")
    pairs = tuple((int(epochs[i]), float(m)) for (i, _), m in zip(validated, miou, strict=True))
    exported, card = exported_validation(path.parent)
    return TrainingLog(path.parent.name, path, epochs.astype(np.int64), loss, pairs, exported, card)


@dataclass
class Run:
    """One ``mafs localize`` output folder, read and validated."""

    path: Path
    metrics: RunMetrics
    frames: RunFrames
    snapshots: ParticleSnapshots | None = None
    route: RouteDir | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.metrics.label or self.metrics.method or self.path.name

    def inputs(self) -> tuple[list[Path], list[Path]]:
        """(files, folders) the report reads for this run: its own files and ``masks/``,
        and the route's ``map/`` and ``route/`` folders."""
        layout = RunLayout(self.path)
        files = [layout.metrics_json, layout.trajectory_csv, layout.scored_csv, layout.snapshots]
        folders = [layout.masks_dir]
        if self.route is not None:
            folders += [self.route.map.path, self.route.route_path]
            files += [self.route.root / MANIFEST_NAME]
        return files, folders


def read_run(run_dir: Path) -> Run:
    """Read a run folder; missing optional parts become notes in the report."""
    layout = RunLayout(run_dir)
    metrics = read_metrics(layout.metrics_json)
    run = Run(run_dir, metrics, read_run_frames(run_dir))
    if layout.snapshots.is_file():
        run.snapshots = read_snapshots(layout.snapshots)
    else:
        run.notes.append(f"no {SNAPSHOT_FILE} (run mafs localize with --save-particles)")
    if run.frames.positions == 0:
        run.notes.append(
            f"no estimated positions: every lat/lon of {TRAJECTORY_CSV} is NaN (the run never "
            "produced an estimate), so the map shows no estimated track"
        )
    if metrics.route is not None:
        try:
            run.route = RouteDir.open(Path(metrics.route))
        except (OSError, ValueError) as exc:
            run.notes.append(f"route {metrics.route} not readable here ({exc}); no map or frames")
    return run
