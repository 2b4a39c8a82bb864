"""The benchmark scenarios: one YAML file each in ``mafs_tools/configs/suites/``.

A suite file sets any key of :class:`Suite` (``filter.*`` is every
:class:`localization.config.FilterConfig` field, ``localize.*`` the measurement options);
``mafs bench SUITE --set KEY=VALUE`` overrides one, ``--show-config`` lists them all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, get_args

from localization.config import FilterConfig
from localization.names import SemanticWeights
from localization.types import LocalizeOptions, Method
from mafs_tools.config import Configured, Range, Setting, build, check_ranges, flatten, read_yaml
from mafs_tools.configs import config_file, config_names
from mafs_tools.errors import ConfigError
from mafs_tools.simulate.disagreement import preset, with_segmenter_error

SUITE_NAMES: tuple[str, ...] = config_names("suites")
MAX_SEEDS = 10_000
"""Most route seeds (each a simulated flight) a suite may ask for."""
MAX_FILTER_SEEDS = 100
MAX_RUNS = 100_000
"""Most runs (route seeds x filter seeds x methods x levels x weightings) in one suite's
grid."""
VALIDATION_SEED = MAX_SEEDS
"""The route seed of a level's validation flight (no test flight has it: route seeds are
``0 .. seeds - 1``), and of a model suite's validation flight."""
FIRST_TRAINING_SEED = MAX_SEEDS + 1
"""The route seed of a model suite's first training flight (the ``i``-th has
``FIRST_TRAINING_SEED + i``: no test or validation flight has it)."""
MaskKind = Literal["simulator", "model", "model-soft"]
"""SWA's masks in a model suite: the simulated route's ``labels/`` (the simulator's
segmenter at the suite's preset), the suite's trained model's argmax, or its class
probabilities (soft masks)."""
MASK_KINDS: tuple[MaskKind, ...] = get_args(MaskKind)


@dataclass(frozen=True)
class SuiteTraining:
    """The model a suite trains for its map (``masks`` naming ``model``): the CPU recipe
    (``mafs train segformer --recipe cpu``) on the labelled true views of ``flights``
    simulated training flights (route seeds from :data:`FIRST_TRAINING_SEED`), validated
    on one more (route seed :data:`VALIDATION_SEED`), exported to ONNX. The flights fly
    the suite's map, preset, height and frame width. None: the recipe's value."""

    flights: Annotated[int, Range(0, 1_000)] = 0
    """Training flights (0: the suite trains no model)."""
    length_m: Annotated[float, Range(1.0, 1_000_000.0, unit="m")] = 2500.0
    rate_hz: Annotated[float, Range(0.0, 60.0, low_open=True, unit="Hz")] = 0.5
    """Frames per second of the training flights, and of the validation flight (0.5 Hz: a
    frame every 20 m at 10 m/s; the model suite flies 16 flights at 0.0625 Hz, a frame
    every 160 m, as the recipe was measured: frames from many places learn more)."""
    validation_length_m: Annotated[float, Range(1.0, 1_000_000.0, unit="m")] = 1200.0
    epochs: Annotated[int | None, Range(1, 10_000)] = None
    """Epochs of the recipe's one stage."""
    input_size: Annotated[int | None, Range(32, 4096, unit="px")] = None
    """The model's input side (frames are resized to it), a multiple of 32."""
    batch_size: Annotated[int | None, Range(1, 4096)] = None

    def overrides(self) -> tuple[str, ...]:
        """The recipe's ``--set`` strings of the settings given here."""
        given = {
            "stages.0.epochs": self.epochs,
            "input_size": self.input_size,
            "stages.0.batch_size": self.batch_size,
        }
        return tuple(f"{key}={value}" for key, value in given.items() if value is not None)


@dataclass(frozen=True)
class Suite:
    """One benchmark scenario: a map, a kind of flight, the methods and the seed grid."""

    name: str = "suite"
    description: str = ""
    zoom: Annotated[int, Range(12, 21)] = 18
    """XYZ zoom of the Helsinki map's grid (18: 0.30 m/px)."""
    preset: str = "paper"
    """Disagreement preset of the simulated flights (``mafs_tools/configs/presets``)."""
    altitude_m: Annotated[float | tuple[float, float], Range(1.0, 10_000.0, unit="m")] = 200.0
    """A fixed flight height, or a (low, high) range, metres."""
    length_m: Annotated[float, Range(1.0, 1_000_000.0, unit="m")] = 4000.0
    rate_hz: Annotated[float, Range(0.0, 60.0, low_open=True, unit="Hz")] = 0.2
    """0.2 Hz at 10 m/s: a frame every 50 m, as MAFS-10 (76 frames over ~4 km)."""
    frame_width: Annotated[int, Range(16, 8192, unit="px")] = 480
    kidnap_frame: int | None = None
    methods: tuple[Method, ...] = ("swa",)
    seeds: Annotated[int, Range(1, MAX_SEEDS)] = 20
    """Route seeds: each simulates its own flight."""
    filter_seeds: Annotated[int, Range(1, MAX_FILTER_SEEDS)] = 1
    """Filter seeds per route: independent runs of the filter on the same flight (the
    bundled suites but ``smoke`` set 3)."""
    map: str = "helsinki"
    """``helsinki`` (the bundled OSM extract at ``zoom``) or ``town`` (a generated suburb
    of near-identical houses, :mod:`mafs_tools.simulate.town`)."""
    barometer_sigma_m: Annotated[float | None, Range(0.0, 1_000.0, unit="m")] = None
    """When set, an altitude prior from take-off height plus barometric relative height is
    simulated: the first frame's altitude plus a seeded error of this 1-sigma, +- 2 sigma,
    becomes the filter's altitude range."""
    segmenter_errors: Annotated[tuple[float, ...], Range(0.0, 100.0)] = ()
    """A sweep of mask quality, one grid axis: each level scales the preset's segmenter
    knobs (:func:`~mafs_tools.simulate.disagreement.with_segmenter_error`: 0 a perfect
    segmenter, 1 the preset's); the routes of one route seed fly the same flight at every
    level. Empty: the preset as it is."""
    weightings: tuple[SemanticWeights, ...] = ()
    """SWA's class weights, one grid axis: ``measured`` from the confusion matrix of a
    held-out validation flight at the run's level (route seed :data:`VALIDATION_SEED`,
    what a model card's validation is to a trained model), or the hand-set ``fixed``
    ones; the SWA runs only (the RGB methods have no class weights). Empty: the hand-set
    weights (runs are given no confusion matrix)."""
    masks: tuple[MaskKind, ...] = ()
    """SWA's masks, one grid axis (SWA's runs only): ``simulator``, ``model`` (the
    suite's trained model's argmax) and ``model-soft`` (its class probabilities); the
    model's runs weigh SWA's classes by its model card's validation confusion matrix.
    Empty: the simulator's."""
    training: SuiteTraining = field(default_factory=SuiteTraining)
    filter: FilterConfig = field(default_factory=FilterConfig)
    localize: LocalizeOptions = field(default_factory=LocalizeOptions)
    """Measurement options; ``method`` and ``seed`` are set per run of the grid."""

    def __post_init__(self) -> None:
        check_ranges(self)
        if not self.methods:
            raise ConfigError("methods must name at least one method (e.g. swa,ncc)")
        for name in ("methods", "segmenter_errors", "weightings", "masks"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                listed = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)
                raise ConfigError(f"{name} lists a value twice: {listed}")
        if self.segmenter_errors:
            settings = preset(self.preset).value
            for error in self.segmenter_errors:  # a level past the preset's limit: now
                with_segmenter_error(settings, error)
        self._check_model()
        levels, weightings = max(1, len(self.segmenter_errors)), max(1, len(self.weightings))
        masks = max(1, len(self.masks))
        runs = self.seeds * self.filter_seeds * len(self.methods) * levels * weightings * masks
        if runs > MAX_RUNS:
            raise ConfigError(
                f"seeds x filter_seeds x methods x segmenter_errors x weightings x masks is {runs:,} "
                f"runs, over {MAX_RUNS:,}: shrink the grid (or run several suites)"
            )

    def _check_model(self) -> None:
        """A model's masks need a model to train; its runs need one map of masks."""
        if not any(kind != "simulator" for kind in self.masks):
            return
        if self.training.flights < 1:
            raise ConfigError(
                "masks names the suite's model but training.flights is 0: set "
                "training.flights (e.g. --set training.flights=2) or drop model from masks"
            )
        if self.segmenter_errors or self.weightings:
            raise ConfigError(
                "a model suite (masks naming model) sweeps no segmenter_errors or weightings: "
                "its model's runs weigh classes by its model card; run them as two suites"
            )
        size = self.training.input_size
        if size is not None and size % 32:
            raise ConfigError(f"training.input_size must be a multiple of 32, got {size}")


def model_training_suite(suite: Suite) -> Suite:
    """The settings of ``suite``'s training and validation flights: its map, preset,
    height and frame width at the training's length and frame rate, without a jump."""
    return Suite(
        name=suite.name, zoom=suite.zoom, preset=suite.preset, altitude_m=suite.altitude_m,
        length_m=suite.training.length_m, rate_hz=suite.training.rate_hz,
        frame_width=suite.frame_width, map=suite.map,
    )  # fmt: skip


def load_suite(
    name_or_path: str | Path, options: Sequence[Setting] = (), overrides: Sequence[str] = ()
) -> Configured[Suite]:
    """Suite ``name`` (a bundled one) or the suite file at a path, in the order of
    :func:`~mafs_tools.config.build`: the suite's file < ``options`` < ``overrides``
    (``--set`` strings)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        settings = read_yaml(path)
        name = path.stem
    else:
        name = str(name_or_path)
        settings = read_yaml(config_file("suites", name), source=f"suites/{name}.yaml")
    return build(Suite, settings, options, overrides, base=Suite(name=name))


def suite_from_tree(tree: dict[str, object], source: str) -> Suite:
    """A suite from its nested-mapping form (a results folder's ``suite.json``)."""
    return build(Suite, flatten(tree, source)).value
