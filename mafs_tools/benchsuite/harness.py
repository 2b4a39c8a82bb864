"""Run a suite: build the map once, simulate each route seed, localise each run of the grid.

The grid is route seed x filter seed x method, and for a quality sweep also segmenter
error level x SWA's weighting. Route seed ``r`` simulates its own flight (the same flight
at every level, with worse masks); filter seed ``k`` of ``K`` runs the filter with seed
``r * K + k``, so with one filter seed per route the filter seed is the route seed, and
every run of a level and weighting has its own. A ``measured`` run's class weights come
from the confusion matrix of the level's validation flight (route seed
:data:`~mafs_tools.benchsuite.suites.VALIDATION_SEED`, kept as ``validation.json`` beside
the level's routes): the test flight's own true views are never read for an estimate.

A model suite (``masks`` naming ``model``) adds SWA's masks as a grid axis: the
simulator's, or a SegFormer trained once for the suite's map by the CPU recipe on
simulated training flights (route seeds from
:data:`~mafs_tools.benchsuite.suites.FIRST_TRAINING_SEED`, validated on one more), kept
under ``WORK/SUITE/model-<fingerprint of its training>/`` (complete once its
``model.json`` is written, last): its argmax or its class probabilities, SWA's class
weights measured from its model card's validation confusion matrix. The harness never
imports the training code: the caller passes a :class:`ModelTrainer`, whose resolved
training settings are part of the model's fingerprint and of its runs', so a changed
recipe trains and runs again.

Each finished run is kept on disk (``WORK/SUITE/runs-<fingerprint>/<run>/run.json``,
written last and atomically, beside its ``trajectory.csv``) and skipped on a rerun, so
an interrupted suite resumes; the fingerprint covers every setting but the grid's size,
so a changed setting starts afresh. Runs go one after another, on a process pool
(``jobs``) or on Ray; ``shard`` keeps the route seeds ``r`` with ``r % n == i``, and
:func:`merge` joins the run folders of several shards into one table.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from localization.measurement.swa import ChannelConfusion, validation_confusion
from localization.names import SemanticWeights
from localization.run import localize_route, semantic_weights
from localization.scored import Scored
from localization.trajectory import trajectory_csv
from localization.types import LocalizeOptions, LocalizeResult, MaskSource, Method
from mafs_tools.benchsuite.suites import (
    FIRST_TRAINING_SEED,
    VALIDATION_SEED,
    MaskKind,
    Suite,
    SuiteTraining,
    model_training_suite,
    suite_from_tree,
)
from mafs_tools.benchsuite.tables import FALSE_LOCK_M, Run
from mafs_tools.camera import camera_preset
from mafs_tools.classes import NUM_CLASSES, UAV_SCHEMA
from mafs_tools.confusion import confusion_matrix, segmentation_scores
from mafs_tools.data import HELSINKI_OSM, bundled_file
from mafs_tools.dataset import RouteDir
from mafs_tools.dataset.atomic import atomic_write_json, atomic_write_text, json_safe
from mafs_tools.dataset.labels import read_label_png
from mafs_tools.dataset.layout import MapLayout, RouteLayout, RunLayout
from mafs_tools.dataset.manifest import MANIFEST_NAME
from mafs_tools.dataset.simulation import read_simulation_record
from mafs_tools.errors import InputError
from mafs_tools.masks import Mask, mask_ids
from mafs_tools.modelcard import Validation, read_model_card, read_validation, write_validation
from mafs_tools.osm import build_map_dir
from mafs_tools.parallel import run_tasks
from mafs_tools.simulate.disagreement import preset, with_segmenter_error
from mafs_tools.simulate.route import SimulationConfig, simulate_route
from mafs_tools.simulate.trajectory import FlightPlan

GRID_KEYS = (
    "description", "seeds", "filter_seeds", "methods", "segmenter_errors", "weightings", "masks",
)  # fmt: skip
"""Suite keys that size the grid (or only describe it): outside the fingerprint (a run's
key names its level, weighting and masks)."""
SUITE_FILE = "suite.json"
RUN_FILE = "run.json"
VALIDATION_FILE = "validation.json"
MODEL_FILE = "best.onnx"
"""A model suite's exported model in its model folder (its card beside it)."""
MODEL_RECORD = "model.json"
"""Written last, atomically, once the model folder holds a finished export."""
Recipe = Mapping[str, Any]
"""Every setting of a model suite's training as the trainer resolves it (the recipe file
with the suite's overrides): JSON-like, part of the fingerprints."""


class ModelTrainer(Protocol):
    """Trains a model suite's model: the CLI's runs the CPU recipe
    (``training.train_export.train_and_export``)."""

    def __call__(self, data: Path, out: Path, training: SuiteTraining, progress: bool) -> Path:
        """``out/best.onnx``: the recipe at ``training``'s sizes trained on the dataset
        folder ``data`` (``images/``, ``masks/``, ``splits.json``) and exported with its
        model card; resumes a run interrupted in ``out``."""
        ...

    def recipe(self, training: SuiteTraining) -> Recipe:
        """The settings :meth:`__call__` trains with at ``training``'s sizes."""
        ...


@dataclass(frozen=True)
class RunSpec:
    """One cell of a suite's grid."""

    method: Method
    route_seed: int
    filter_seed: int
    segmenter_error: float | None = None
    """The run's level of a quality sweep (None: the suite's preset as it is)."""
    weighting: SemanticWeights | None = None
    """SWA's class weights (None: the hand-set ones, and no confusion matrix)."""
    masks: MaskKind | None = None
    """SWA's masks in a model suite (None: the route's, as ``simulator``)."""

    @property
    def key(self) -> str:
        """The run's folder name (``e2.5-measured-swa-r0003-f00009`` in a sweep,
        ``model-soft-swa-r0003-f00009`` in a model suite)."""
        level = "" if self.segmenter_error is None else f"e{self.segmenter_error:.10g}-"
        weighting = "" if self.weighting is None else f"{self.weighting}-"
        masks = "" if self.masks is None else f"{self.masks}-"
        seeds = f"r{self.route_seed:04d}-f{self.filter_seed:05d}"
        return f"{level}{weighting}{masks}{self.method}-{seeds}"

    @property
    def uses_model(self) -> bool:
        """Whether SWA runs on the suite's trained model's masks."""
        return self.masks is not None and self.masks != "simulator"


@dataclass(frozen=True)
class Task:
    """What a worker needs for one run: picklable, self-contained."""

    suite: Suite
    work: Path
    spec: RunSpec
    osm_file: Path | None = None
    model: Path | None = None
    """The suite's exported model (a model suite's ``model`` runs)."""


@dataclass(frozen=True)
class RunOutput:
    run: Run
    trajectory_csv: str
    class_weights: dict[str, float] | None = None
    """SWA's measured per-class weights the run used (None: the hand-set ones)."""


def _tree(value: Any) -> Any:
    return json.loads(json.dumps(asdict(value), default=list))


def fingerprint(suite: Suite, recipe: Recipe | None = None) -> str:
    """12 hex digits of every setting that changes a run's result (not the grid's size);
    for a suite that trains a model, also its trainer's ``recipe`` (required)."""
    tree = {k: v for k, v in _tree(suite).items() if k not in GRID_KEYS}
    tree["localize"].pop("device", None)
    if not trains_model(suite):  # as before the model suite: the same runs folders
        tree.pop("training")
    else:
        tree["recipe"] = _recipe_tree(suite, recipe)
    text = json.dumps(tree, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _recipe_tree(suite: Suite, recipe: Recipe | None) -> Any:
    if recipe is None:
        raise InputError(f"suite {suite.name} trains a model: pass its trainer's recipe")
    return json.loads(json.dumps(dict(recipe), sort_keys=True))


def runs_dir(work: Path, suite: Suite, recipe: Recipe | None = None) -> Path:
    """Where the finished runs of ``suite`` are kept (``recipe``: as :func:`fingerprint`)."""
    return work / suite.name / f"runs-{fingerprint(suite, recipe)}"


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created) while the block runs: concurrent
    workers wait for each other instead of building the same map or route twice."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def trains_model(suite: Suite) -> bool:
    """Whether ``suite``'s grid runs SWA on a model it trains."""
    return any(kind != "simulator" for kind in suite.masks)


def run_grid(suite: Suite) -> list[RunSpec]:
    """Every run of ``suite``: segmenter error levels x route seeds x filter seeds x
    methods x weightings x masks (SWA's only), in that order."""
    per_route = suite.filter_seeds
    levels: tuple[float | None, ...] = suite.segmenter_errors or (None,)
    weightings: tuple[SemanticWeights | None, ...] = suite.weightings or (None,)
    kinds: tuple[MaskKind | None, ...] = suite.masks or (None,)
    return [
        RunSpec(method, route_seed, route_seed * per_route + k, level, weighting, masks)
        for level in levels
        for route_seed in range(suite.seeds)
        for k in range(per_route)
        for method in suite.methods
        for weighting in (weightings if method == "swa" else (None,))
        for masks in (kinds if method == "swa" else (None,))
    ]


def prepare_town(work: Path, zoom: int, seed: int = 0) -> Path:
    """The generated suburb at ``zoom`` (labels only) under ``work``, built once."""
    from mafs_tools.dataset import MapInfo, write_map_dir
    from mafs_tools.simulate.town import TownLayout, generate_town, town_georef

    map_dir = RouteLayout(work / f"town-z{zoom}-s{seed}").map_dir
    with _locked(map_dir.parent / ".lock"):
        if not MapLayout(map_dir).map_json.is_file():
            layout = TownLayout()
            georef = town_georef(layout.size_m, zoom)
            labels = generate_town(georef, layout, np.random.default_rng(seed))
            info = MapInfo(georef, extra={"label_source": "generated town (mafs bench)"})
            write_map_dir(map_dir, info, labels=labels)
    return map_dir


def prepare_map(
    work: Path, zoom: int, osm_file: Path | None = None, kind: str = "helsinki"
) -> Path:
    """The suite's semantic map at ``zoom`` under ``work``, built once: Helsinki (with
    stand-in image) or, for ``kind="town"``, the generated suburb.

    ``osm_file``: another extract instead of the bundled one.
    """
    if kind == "town":
        return prepare_town(work, zoom)
    if kind != "helsinki":
        raise InputError(f"unknown suite map {kind!r}: use helsinki or town")
    name = "helsinki" if osm_file is None else Path(osm_file).name.split(".")[0]
    layout = RouteLayout(work / f"{name}-z{zoom}").map
    map_dir = layout.path
    with _locked(map_dir.parent / ".lock"):
        if not layout.map_json.is_file() or not layout.image_png.is_file():
            if osm_file is not None:
                build_map_dir(osm_file, map_dir, zoom=zoom, image=True, force=True)
            else:
                with bundled_file(HELSINKI_OSM) as bundled:
                    build_map_dir(bundled, map_dir, zoom=zoom, image=True, force=True)
    return map_dir


def simulation_config(
    suite: Suite, seed: int, segmenter_error: float | None = None
) -> SimulationConfig:
    """The simulated flight of ``suite`` for route seed ``seed``, its masks at
    ``segmenter_error`` (None: the preset's)."""
    disagreement = preset(suite.preset).value
    if segmenter_error is not None:
        disagreement = with_segmenter_error(disagreement, segmenter_error)
    plan = FlightPlan(
        length_m=suite.length_m,
        rate_hz=suite.rate_hz,
        altitude_m=suite.altitude_m,
        kidnap_frame=suite.kidnap_frame,
    )
    return SimulationConfig(
        plan=plan,
        preset=suite.preset,
        disagreement=disagreement,
        camera=camera_preset("mavic3e-wide"),
        frame_width=suite.frame_width,
        seed=seed,
    )


def route_dir(work: Path, suite: Suite, seed: int, segmenter_error: float | None = None) -> Path:
    """The simulated flight of route seed ``seed`` (one folder per simulation setting)."""
    spec = json.dumps(simulation_config(suite, 0, segmenter_error).to_json(), sort_keys=True)
    digest = hashlib.sha256(f"{suite.map}{suite.zoom}{spec}".encode()).hexdigest()[:8]
    return work / suite.name / f"routes-{digest}" / f"seed{seed:04d}"


def simulate(
    suite: Suite, map_dir: Path, out: Path, seed: int, segmenter_error: float | None = None
) -> RouteDir:
    """The route of ``seed`` at ``out``: simulated unless a finished one is there."""
    with _locked(out.parent / f".{out.name}.lock"):
        if not (out / MANIFEST_NAME).is_file():
            config = simulation_config(suite, seed, segmenter_error)
            simulate_route(map_dir, out, config, progress=False)
    return RouteDir.open(out)


def mask_validation(route: RouteDir) -> Validation:
    """The route's segmenter masks (``labels/``) scored against its true views
    (``labels_true/``) over every frame: what a model card's validation says of a model."""
    matrix = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for frame in route.frames.frame:
        mask = read_label_png(route.layout.label_path(frame), UAV_SCHEMA)
        truth = read_label_png(route.layout.true_label_path(frame), UAV_SCHEMA)
        matrix += confusion_matrix(mask, truth)
    scores = segmentation_scores(matrix)
    return Validation(scores.miou, scores.iou, tuple(tuple(int(v) for v in row) for row in matrix))


def level_validation(
    work: Path, suite: Suite, map_dir: Path, segmenter_error: float | None
) -> Validation:
    """The validation of the segmenter at ``segmenter_error``: its masks on the level's
    held-out flight (route seed ``VALIDATION_SEED``), measured once and kept as
    ``validation.json`` beside the level's routes."""
    out = route_dir(work, suite, VALIDATION_SEED, segmenter_error)
    path = out.parent / VALIDATION_FILE
    with _locked(out.parent / f".{VALIDATION_FILE}.lock"):
        if not path.is_file():
            route = simulate(suite, map_dir, out, VALIDATION_SEED, segmenter_error)
            write_validation(path, mask_validation(route))
    return read_validation(path)


def mask_miou(route: RouteDir) -> float:
    """The mIoU of ``route``'s masks against its true views, as its ``simulation.json``
    records it (NaN for a route without it)."""
    summary = read_simulation_record(route.layout.simulation_json).summary
    value = summary.get("mask_miou")
    return float(value) if isinstance(value, int | float) else math.nan


def reconverge_frames(suite: Suite, scored: Scored) -> int:
    """Kidnap suite: frames from the jump to the first converged estimate within 10 m
    (-1: never; 0 for suites without a jump)."""
    if suite.kidnap_frame is None:
        return 0
    back = np.flatnonzero(scored.converged & (scored.error_m <= 10.0))
    back = back[back >= suite.kidnap_frame]
    return int(back[0]) - suite.kidnap_frame if len(back) else -1


def false_lock_frames(scored: Scored) -> int:
    """Frames declared converged whose horizontal error is over ``FALSE_LOCK_M``."""
    return int(np.sum(scored.converged & (scored.error_m > FALSE_LOCK_M)))


def run_options(suite: Suite, spec: RunSpec) -> LocalizeOptions:
    """The measurement options of one run of the grid: its method, seed, weighting and,
    on a model's masks, soft masks or not (its class weights measured)."""
    options = replace(suite.localize, method=spec.method, seed=spec.filter_seed)
    if spec.weighting is not None:
        options = replace(options, semantic_weights=spec.weighting)
    if spec.uses_model:
        soft = spec.masks == "model-soft"
        options = replace(options, semantic_weights="measured", soft_masks=soft)
    return options


def localize(
    suite: Suite,
    route: RouteDir,
    spec: RunSpec,
    confusion: ChannelConfusion | None = None,
    masks: MaskSource | None = None,
) -> LocalizeResult:
    """Localise ``route`` for one run of the grid; ``confusion``: the segmenter's
    validation confusion that a ``measured`` run weighs SWA's classes by; ``masks``: a
    model's masks of the route's frames (None: the route's ``labels/``)."""
    options = run_options(suite, spec)
    config = suite.filter
    if suite.barometer_sigma_m is not None:
        # A simulated sensor reading (like the odometry columns): truth plus seeded error.
        sigma = suite.barometer_sigma_m
        error = float(np.random.default_rng([spec.route_seed, 77]).normal(0.0, sigma))
        prior = float(route.frames.alt_m[0]) + error
        window = (max(1.0, prior - 2 * sigma), prior + 2 * sigma)
        config = replace(config, altitude=replace(config.altitude, range_m=window))
    return localize_route(route, config, options, masks=masks, progress=False, confusion=confusion)


def score_run(suite: Suite, route: RouteDir, spec: RunSpec, result: LocalizeResult) -> Run:
    """One row of ``runs.csv``."""
    m, scored = result.metrics, result.scored
    if m is None or scored is None:
        raise ValueError(f"{route.root}: no frames were localised")
    return Run(
        suite=suite.name,
        method=spec.method,
        seed=spec.route_seed,
        filter_seed=spec.filter_seed,
        frames=m.frames,
        fitting_frame=m.fitting_frame,
        fitting_time_s=m.fitting_time_s,
        finish_time_s=m.finish_time_s,
        rmse_m=m.rmse_m,
        median_m=m.median_m,
        recall_at_10=m.recall_at_10,
        median_alt_error_m=m.median_alt_error_m,
        median_yaw_error_deg=m.median_yaw_error_deg,
        reconverge_frames=reconverge_frames(suite, scored),
        false_lock_frames=false_lock_frames(scored),
        segmenter_error=1.0 if spec.segmenter_error is None else spec.segmenter_error,
        semantic_weights="measured" if spec.uses_model else spec.weighting or "fixed",
        mask_miou=mask_miou(route),
        masks=spec.masks or "simulator",
    )


def recording(masks: MaskSource, kept: dict[int, NDArray[np.uint8]]) -> MaskSource:
    """``masks``, keeping each frame's class ids (a soft mask's argmax) in ``kept``."""

    def read(index: int) -> Mask:
        mask = masks(index)
        kept[index] = mask_ids(mask)
        return mask

    return read


def kept_masks_miou(route: RouteDir, kept: dict[int, NDArray[np.uint8]]) -> float:
    """The mIoU of the masks ``kept`` (frame index -> class ids) against the route's true
    views, scored after the run (the masks at the true views' size, nearest class)."""
    import cv2

    matrix = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for index, ids in kept.items():
        truth = read_label_png(route.layout.true_label_path(route.frames.frame[index]), UAV_SCHEMA)
        if ids.shape != truth.shape:
            size = truth.shape[::-1]
            ids = np.asarray(cv2.resize(ids, size, interpolation=cv2.INTER_NEAREST), np.uint8)
        matrix += confusion_matrix(ids, truth)
    return segmentation_scores(matrix).miou


def model_run(task: Task, route: RouteDir) -> RunOutput:
    """A run on the suite's model's masks of ``route``'s frames (argmax or soft), SWA's
    class weights measured from its card; the row records the masks' mIoU on this
    flight (scored after the run) and the card's validation mIoU."""
    from mafs_tools.inference import Segmenter

    suite, spec = task.suite, task.spec
    if task.model is None:
        raise InputError(f"run {spec.key} needs the suite's model: prepare it first")
    segmenter = Segmenter(task.model)
    validation = segmenter.card.validation
    if validation is None:
        raise InputError(f"{task.model}: its model card has no validation; retrain the suite")
    confusion = validation_confusion(validation)
    kept: dict[int, NDArray[np.uint8]] = {}
    source = segmenter.route_masks(route, prefetch=False, soft=spec.masks == "model-soft")
    result = localize(suite, route, spec, confusion, recording(source, kept))
    weights = semantic_weights(run_options(suite, spec), confusion) or {}
    run = replace(
        score_run(suite, route, spec, result),
        mask_miou=kept_masks_miou(route, kept),
        model_val_miou=validation.miou,
    )
    rounded = {c.name.lower(): round(w, 4) for c, w in weights.items()}
    return RunOutput(run, trajectory_csv(result.estimates), rounded)


def execute(task: Task) -> RunOutput:
    """One run of the grid, from the map to the scored row (what a worker does)."""
    suite, spec, level = task.suite, task.spec, task.spec.segmenter_error
    map_dir = prepare_map(task.work, suite.zoom, task.osm_file, suite.map)
    out = route_dir(task.work, suite, spec.route_seed, level)
    route = simulate(suite, map_dir, out, spec.route_seed, level)
    if spec.uses_model:
        return model_run(task, route)
    confusion = None
    if spec.weighting == "measured":
        matrix = level_validation(task.work, suite, map_dir, level).confusion_matrix
        confusion = ChannelConfusion.from_uav_matrix(np.asarray(matrix))
    result = localize(suite, route, spec, confusion)
    weights = semantic_weights(run_options(suite, spec), confusion)
    return RunOutput(
        score_run(suite, route, spec, result),
        trajectory_csv(result.estimates),
        None if weights is None else {c.name.lower(): round(w, 4) for c, w in weights.items()},
    )


def store(folder: Path, spec: RunSpec, output: RunOutput) -> None:
    """Keep a finished run: its trajectory, then (last, atomically) its ``run.json`` (the
    spec, the row and the measured class weights, if any)."""
    atomic_write_text(RunLayout(folder / spec.key).trajectory_csv, output.trajectory_csv)
    record = {"spec": asdict(spec), "run": json_safe(asdict(output.run))}
    if output.class_weights is not None:
        record["class_weights"] = output.class_weights
    atomic_write_json(folder / spec.key / RUN_FILE, record)


def finished(folder: Path) -> dict[str, Run]:
    """The runs kept in ``folder``, by key."""
    runs: dict[str, Run] = {}
    for path in sorted(folder.glob(f"*/{RUN_FILE}")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            undefined = {k: math.nan for k, v in data["run"].items() if v is None}  # null: NaN
            runs[path.parent.name] = Run(**{**data["run"], **undefined})
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path}: not a finished run ({exc}); delete its folder") from None
    return runs


def check_shard(suite: Suite, shard: tuple[int, int] | None) -> None:
    """Refuse a shard that holds no route seed (shard ``i`` holds the seeds ``r % n == i``
    of ``0 .. seeds - 1``), e.g. a job array larger than the suite."""
    if shard is not None and not 0 <= shard[0] < min(shard[1], suite.seeds):
        index, count = shard
        raise InputError(
            f"shard {index}/{count} holds no route seed: the suite has {suite.seeds} "
            f"(0..{suite.seeds - 1}); use at most {suite.seeds} shards, or more --seeds"
        )


def select_shard(grid: Sequence[RunSpec], shard: tuple[int, int] | None) -> list[RunSpec]:
    """The runs of shard ``(i, n)``: those of route seeds ``r`` with ``r % n == i``."""
    if shard is None:
        return list(grid)
    index, count = shard
    return [spec for spec in grid if spec.route_seed % count == index]


def model_fingerprint(suite: Suite, recipe: Recipe) -> str:
    """12 hex digits of every setting of ``suite``'s model: its training flights (map,
    simulation), the training's sizes and the trainer's ``recipe``."""
    flights = simulation_config(model_training_suite(suite), 0).to_json()
    tree = {"map": suite.map, "zoom": suite.zoom, "flights": flights,
            "training": _tree(suite.training), "recipe": _recipe_tree(suite, recipe)}  # fmt: skip
    return hashlib.sha256(json.dumps(tree, sort_keys=True).encode()).hexdigest()[:12]


def model_dir(work: Path, suite: Suite, recipe: Recipe) -> Path:
    """Where ``suite``'s model is trained and kept (``recipe``: its trainer's)."""
    return work / suite.name / f"model-{model_fingerprint(suite, recipe)}"


def training_data(work: Path, suite: Suite, map_dir: Path, out: Path) -> dict[str, int]:
    """A dataset folder at ``out`` (``images/``, ``masks/``, ``splits.json`` written
    last) of ``suite``'s training flights and its validation flight, simulated once: each
    frame with its true view (what an annotator would draw). Returns frames per split."""
    flights = model_training_suite(suite)
    seeds = [("train", flights, FIRST_TRAINING_SEED + i) for i in range(suite.training.flights)]
    validation = replace(flights, length_m=suite.training.validation_length_m)
    splits: dict[str, list[str]] = {"train": [], "val": []}
    if (out / "splits.json").is_file():
        splits = json.loads((out / "splits.json").read_text(encoding="utf-8"))
        return {name: len(stems) for name, stems in splits.items()}
    shutil.rmtree(out, ignore_errors=True)  # an interrupted copy
    (out / "images").mkdir(parents=True)
    (out / "masks").mkdir()
    for split, settings, seed in [*seeds, ("val", validation, VALIDATION_SEED)]:
        route = simulate(settings, map_dir, route_dir(work, settings, seed), seed)
        for index, name in enumerate(route.frames.frame):
            image = route.frame_path(index)
            stem = f"s{seed:05d}-{Path(name).stem}"
            shutil.copyfile(image, out / "images" / f"{stem}{image.suffix}")
            shutil.copyfile(route.layout.true_label_path(name), out / "masks" / f"{stem}.png")
            splits[split].append(stem)
    atomic_write_json(out / "splits.json", splits)
    return {name: len(stems) for name, stems in splits.items()}


def prepare_model(
    work: Path,
    suite: Suite,
    map_dir: Path,
    trainer: ModelTrainer,
    recipe: Recipe,
    progress: bool = True,
) -> Path:
    """``suite``'s exported model, trained once by ``trainer`` (whose ``recipe`` it is;
    an interrupted training resumes); its ``model.json`` records the frames, the
    training's wall seconds and the val mIoU."""
    folder = model_dir(work, suite, recipe)
    with _locked(folder.parent / f".{folder.name}.lock"):
        if not (folder / MODEL_RECORD).is_file():
            frames = training_data(work, suite, map_dir, folder / "data")
            start = time.perf_counter()
            model = trainer(folder / "data", folder, suite.training, progress)
            if model != folder / MODEL_FILE:
                raise InputError(f"{model}: the trainer must write {folder / MODEL_FILE}")
            validation = read_model_card(model).validation
            record = {
                "fingerprint": model_fingerprint(suite, recipe),
                "training": _tree(suite.training), "recipe": recipe,
                "frames": frames, "train_wall_s": round(time.perf_counter() - start, 1),
                "val_miou": None if validation is None else validation.miou,
            }  # fmt: skip
            atomic_write_json(folder / MODEL_RECORD, record)
    return folder / MODEL_FILE


def run_suite(
    suite: Suite,
    work: Path,
    progress: bool = True,
    osm_file: Path | None = None,
    jobs: int = 1,
    ray: str | None = None,
    shard: tuple[int, int] | None = None,
    trainer: ModelTrainer | None = None,
) -> list[Run]:
    """Every run of the suite's grid (or of one shard), in grid order; finished runs on
    disk are reused, the others run serially, on ``jobs`` processes or on Ray; a model
    suite's model is trained first (by ``trainer``), once."""
    from tqdm import tqdm

    check_shard(suite, shard)  # before any folder is made
    recipe = None
    if trains_model(suite):
        if trainer is None:
            raise InputError(f"suite {suite.name} trains a model: pass a trainer")
        recipe = _recipe_tree(suite, trainer.recipe(suite.training))  # resolved once
    folder = runs_dir(work, suite, recipe)
    atomic_write_json(
        folder / SUITE_FILE,
        {
            "fingerprint": fingerprint(suite, recipe),
            "suite": _tree(suite),
            "recipe": recipe,
        },
    )
    grid = select_shard(run_grid(suite), shard)
    done = finished(folder)
    todo = [spec for spec in grid if spec.key not in done]
    model = None
    if any(spec.uses_model for spec in todo) and trainer is not None and recipe is not None:
        map_dir = prepare_map(work, suite.zoom, osm_file, suite.map)
        model = prepare_model(work, suite, map_dir, trainer, recipe, progress)
    elif todo and ray is None and jobs == 1:
        prepare_map(work, suite.zoom, osm_file, suite.map)
    tasks = [Task(suite, work, spec, osm_file, model) for spec in todo]
    bar = tqdm(total=len(grid), initial=len(grid) - len(todo), desc=f"bench {suite.name}",
               unit="run", disable=not progress)  # fmt: skip
    for index, output in run_tasks(execute, tasks, jobs=jobs, ray=ray):
        store(folder, todo[index], output)
        done[todo[index].key] = output.run
        bar.update()
    bar.close()
    return [done[spec.key] for spec in grid]


def merge(folders: Sequence[Path]) -> tuple[Suite, list[Run]]:
    """The suite and every run of its grid from the run folders of its shards (each a
    ``runs-*`` folder, or a folder holding one, such as a shard's ``--work``)."""
    found: list[Path] = []
    for folder in folders:
        files = [folder / SUITE_FILE] if (folder / SUITE_FILE).is_file() else []
        files = files or sorted(folder.glob(f"**/runs-*/{SUITE_FILE}"))
        if len(files) != 1:
            what = "no" if not files else f"{len(files)}"
            raise InputError(
                f"{folder}: {what} suite run folders (runs-*/{SUITE_FILE}) found; pass one"
            )
        found.append(files[0])
    first = json.loads(found[0].read_text(encoding="utf-8"))
    runs: dict[str, Run] = {}
    for path in found:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data != first:
            raise InputError(f"{path}: another suite or grid than {found[0]}; shards must match")
        runs.update(finished(path.parent))
    suite = suite_from_tree(first["suite"], str(found[0]))
    grid = run_grid(suite)
    missing = [spec.key for spec in grid if spec.key not in runs]
    if missing:
        raise InputError(
            f"{found[0].parent}: {len(missing)} of {len(grid)} runs missing from the shards "
            f"(first: {missing[0]}); run the missing shards or pass their folders"
        )
    return suite, [runs[spec.key] for spec in grid]
