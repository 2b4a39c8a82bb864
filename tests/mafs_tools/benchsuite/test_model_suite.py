"""The model suite (issue 20 item 4): the CPU recipe trained once for the suite's map on
simulated training flights, exported, and SWA-PF on its masks beside the simulator's."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from localization.maps import MODEL_CLASSES
from localization.measurement.swa import ChannelConfusion
from localization.observation import DEFAULT_CLASS_WEIGHTS
from mafs_tools.benchsuite.harness import (
    MODEL_FILE,
    MODEL_RECORD,
    RunSpec,
    fingerprint,
    model_dir,
    prepare_map,
    run_grid,
    runs_dir,
)
from mafs_tools.benchsuite.suites import (
    FIRST_TRAINING_SEED,
    VALIDATION_SEED,
    SuiteTraining,
    load_suite,
)
from mafs_tools.cli.bench import RecipeTrainer
from mafs_tools.cli.main import main
from mafs_tools.config import parse_set
from mafs_tools.errors import ConfigError, InputError
from mafs_tools.modelcard import read_model_card
from training.train_export import train_and_export

TOY = [
    "length_m=300", "frame_width=128", "zoom=17",
    "filter.particles=300", "filter.adaptive.min_particles=100",
    "training.flights=1", "training.length_m=300", "training.validation_length_m=150",
    "training.rate_hz=0.5",
    "training.epochs=1", "training.input_size=64",
]  # fmt: skip
"""The model suite at toy size: one 300 m training flight (16 frames), 1 epoch at 64 px."""
MASKS = ("simulator", "model", "model-soft")


def _toy_suite(seeds: int = 1):  # type: ignore[no-untyped-def]
    return load_suite("model", parse_set([*TOY, f"seeds={seeds}", "filter_seeds=1"])).value


def _model_dir(work: Path, suite) -> Path:  # type: ignore[no-untyped-def]
    """The suite's model folder, as ``mafs bench`` names it (its recipe's settings)."""
    return model_dir(work, suite, RecipeTrainer().recipe(suite.training))


def _bench(work: Path, seeds: int, doc: Path | None = None) -> int:
    sets = [part for item in TOY for part in ("--set", item)]
    command = ["bench", "model", "--work", str(work), "--seeds", str(seeds), "--filter-seeds", "1"]
    return main([*command, *(["--doc", str(doc)] if doc else []), "--quiet", *sets])


def _stamp(path: Path) -> tuple[int, bytes]:
    return path.stat().st_mtime_ns, path.read_bytes()


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``mafs bench model`` at toy size with ``--doc``: (work, doc)."""
    work = tmp_path_factory.mktemp("bench")
    prepare_map(work, 17)
    doc = tmp_path_factory.mktemp("doc") / "benchmarks.md"
    assert _bench(work, 1, doc) == 0
    return work, doc


def test_the_grid_is_routes_by_masks_for_swa_only() -> None:
    suite = load_suite("model", parse_set(["seeds=2", "filter_seeds=1", "methods=[swa, ncc]"]))
    grid = run_grid(suite.value)
    assert grid[:4] == [
        RunSpec("swa", 0, 0, masks="simulator"), RunSpec("swa", 0, 0, masks="model"),
        RunSpec("swa", 0, 0, masks="model-soft"), RunSpec("ncc", 0, 0),
    ]  # fmt: skip
    assert len(grid) == 2 * 4 and len({s.key for s in grid}) == len(grid)
    assert grid[2].key == "model-soft-swa-r0000-f00000"
    assert [s.uses_model for s in grid[:4]] == [False, True, True, False]


def test_a_model_suite_needs_training_flights_and_no_sweep() -> None:
    with pytest.raises(ConfigError, match=r"training\.flights is 0"):
        load_suite("model", parse_set(["training.flights=0"]))
    with pytest.raises(ConfigError, match="sweeps no segmenter_errors"):
        load_suite("model", parse_set(["weightings=[fixed]"]))
    with pytest.raises(ConfigError, match="multiple of 32"):
        load_suite("model", parse_set(["training.input_size=100"]))
    assert load_suite("model", parse_set(["masks=[simulator]", "training.flights=0"]))


def test_training_settings_change_no_other_suite_s_runs_folder() -> None:
    smoke = load_suite("smoke").value
    assert fingerprint(replace(smoke, training=SuiteTraining(flights=3))) == fingerprint(smoke)
    toy = _toy_suite()
    other = replace(toy, training=replace(toy.training, epochs=2))
    recipe = RecipeTrainer().recipe
    assert fingerprint(other, recipe(other.training)) != fingerprint(toy, recipe(toy.training))
    assert _model_dir(Path("w"), other) != _model_dir(Path("w"), toy)
    with pytest.raises(InputError, match="pass its trainer's recipe"):
        fingerprint(toy)


def test_a_changed_recipe_trains_and_runs_again() -> None:
    """The recipe file's settings (not only the suite's overrides) are in both
    fingerprints: a recipe with another learning rate is another model and other runs."""
    toy = _toy_suite()
    recipe = RecipeTrainer().recipe(toy.training)
    assert recipe["stages"][0]["epochs"] == 1 and recipe["input_size"] == 64  # the overrides
    changed = {**recipe, "lr": recipe["lr"] / 2}
    assert model_dir(Path("w"), toy, changed) != model_dir(Path("w"), toy, recipe)
    assert runs_dir(Path("w"), toy, changed) != runs_dir(Path("w"), toy, recipe)
    assert model_dir(Path("w"), toy, dict(recipe)) == model_dir(Path("w"), toy, recipe)


def test_the_suite_runs_through_the_cli_a_row_per_masks(bench: tuple[Path, Path]) -> None:
    work, doc = bench
    results = work / "model" / "results"
    with open(results / "table.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["masks"], r["semantic_weights"], r["method"]) for r in rows] == [
        ("simulator", "fixed", "swa"), ("model", "measured", "swa"),
        ("model-soft", "measured", "swa"),
    ]  # fmt: skip
    card = read_model_card(_model_dir(work, _toy_suite()) / MODEL_FILE)
    assert card.validation is not None and 0.0 < card.validation.miou < 1.0
    for row in rows:
        assert float(row["runs"]) == 1.0
        assert 0.0 <= float(row["recall_at_10"]) <= 100.0
        assert 0.0 <= float(row["false_lock_share"]) <= 1.0
        assert float(row["converged_runs"]) in (0.0, 1.0)
        assert 0.0 < float(row["mask_miou"]) < 1.0
    assert np.isnan(float(rows[0]["model_val_miou"]))
    assert [float(r["model_val_miou"]) for r in rows[1:]] == [card.validation.miou] * 2
    # one model, two ways of reading it: the argmax of the soft masks is the argmax mask
    assert rows[1]["mask_miou"] == rows[2]["mask_miou"] != rows[0]["mask_miou"]
    table = (results / "table.md").read_text()
    assert f"**val mIoU {card.validation.miou:.3f}**" in table
    assert table.count("| measured |") == 2 and table.count("| simulator |") == 1
    assert table in doc.read_text()
    record = json.loads((_model_dir(work, _toy_suite()) / MODEL_RECORD).read_text())
    assert record["frames"] == {"train": 16, "val": 9}  # 300 m and 150 m at 0.5 Hz
    assert record["val_miou"] == card.validation.miou


def test_the_model_trains_on_its_own_flights_held_out_from_the_tests(
    bench: tuple[Path, Path],
) -> None:
    work, _ = bench
    data = _model_dir(work, _toy_suite()) / "data"
    splits = json.loads((data / "splits.json").read_text())
    assert {s.split("-")[0] for s in splits["train"]} == {f"s{FIRST_TRAINING_SEED:05d}"}
    assert {s.split("-")[0] for s in splits["val"]} == {f"s{VALIDATION_SEED:05d}"}
    assert sorted(p.stem for p in (data / "masks").glob("*.png")) == sorted(
        splits["train"] + splits["val"]
    )


def test_the_model_card_s_confusion_weighs_the_model_s_runs(bench: tuple[Path, Path]) -> None:
    """Both model runs record the class weights measured from the card's validation
    confusion matrix; the simulator's run the hand-set ones (none recorded)."""
    work, _ = bench
    suite = _toy_suite()
    card = read_model_card(_model_dir(work, suite) / MODEL_FILE)
    assert card.validation is not None
    confusion = ChannelConfusion.from_uav_matrix(np.asarray(card.validation.confusion_matrix))
    measured = {c.name.lower(): round(w, 4) for c, w in confusion.class_weights().items()}
    hand_set = {c.name.lower(): round(DEFAULT_CLASS_WEIGHTS.get(c, 1.0), 4) for c in MODEL_CLASSES}
    assert measured != hand_set
    folder = runs_dir(work, suite, RecipeTrainer().recipe(suite.training))
    records = {
        m: json.loads((folder / f"{m}-swa-r0000-f00000" / "run.json").read_text()) for m in MASKS
    }
    assert "class_weights" not in records["simulator"]
    assert records["model"]["class_weights"] == records["model-soft"]["class_weights"] == measured
    tracks = {m: (folder / f"{m}-swa-r0000-f00000" / "trajectory.csv").read_text() for m in MASKS}
    assert len(set(tracks.values())) == 3  # three kinds of masks, three estimates


def test_a_second_run_reuses_the_model(bench: tuple[Path, Path]) -> None:
    """More route seeds on the same settings: new runs on the model trained before, whose
    checkpoint, export and record are untouched."""
    work, _ = bench
    folder = _model_dir(work, _toy_suite())
    files = [folder / "run" / "best.pt", folder / MODEL_FILE, folder / MODEL_RECORD]
    before = [_stamp(path) for path in files]
    assert _bench(work, 2) == 0
    assert [_stamp(path) for path in files] == before
    with open(work / "model" / "results" / "runs.csv", newline="") as handle:
        runs = list(csv.DictReader(handle))
    assert [(r["seed"], r["masks"]) for r in runs] == [(s, m) for s in "01" for m in MASKS]
    assert len(list(work.glob("model/model-*"))) == 1


def test_a_training_with_a_damaged_last_checkpoint_starts_afresh(
    bench: tuple[Path, Path], tmp_path: Path
) -> None:
    work, _ = bench
    out = tmp_path / "model"
    (out / "run").mkdir(parents=True)
    (out / "run" / "last.pt").write_bytes(b"not a checkpoint")
    toy = ["input_size=64", "stages.0.epochs=1"]
    path = train_and_export(_model_dir(work, _toy_suite()) / "data", out, "cpu", toy, False)
    assert path == out / MODEL_FILE
    card = read_model_card(path)
    assert card.validation is not None and card.input_size == (64, 64)
    assert (out / "run" / "last.pt").stat().st_size > 1000
