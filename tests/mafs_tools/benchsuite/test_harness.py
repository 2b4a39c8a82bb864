"""The suite harness: library calls only, package data, the run grid, Table II."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from localization.maps import MODEL_CLASSES
from localization.measurement.swa import ChannelConfusion
from localization.names import SemanticWeights
from localization.observation import DEFAULT_CLASS_WEIGHTS
from localization.trajectory import trajectory_csv
from mafs_tools.benchsuite.harness import (
    RunSpec,
    localize,
    mask_miou,
    mask_validation,
    prepare_map,
    route_dir,
    run_grid,
    run_suite,
    runs_dir,
    simulate,
)
from mafs_tools.benchsuite.suites import SUITE_NAMES, VALIDATION_SEED, Suite, load_suite
from mafs_tools.benchsuite.tables import Run
from mafs_tools.cli.main import main
from mafs_tools.config import parse_set
from mafs_tools.dataset import MapDir, RouteDir
from mafs_tools.errors import ConfigError
from mafs_tools.modelcard import read_validation

TINY = [
    "--seeds", "1", "--methods", "swa",
    "--set", "length_m=150", "--set", "filter.particles=300", "--set", "filter.adaptive.min_particles=100",
]  # fmt: skip


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bench work folder with the zoom-17 Helsinki map already built."""
    root = tmp_path_factory.mktemp("bench")
    prepare_map(root, 17)
    return root


def test_every_bundled_suite_loads_from_package_data() -> None:
    assert SUITE_NAMES == (
        "fixed200", "variable", "kidnap", "hard", "repetitive", "repetitive-hard",
        "repetitive-free-altitude", "repetitive-barometer", "segmentation-quality", "model",
        "smoke",
    )  # fmt: skip
    assert load_suite("hard").value.filter_seeds == 3  # every real suite: 3 filter seeds
    town = load_suite("repetitive-free-altitude").value
    assert town.map == "town" and town.filter.altitude.noise_m is None
    assert load_suite("repetitive-barometer").value.barometer_sigma_m == 5.0
    fixed = load_suite("fixed200").value
    assert fixed.methods == ("swa", "ncc", "hist", "mi", "orb")
    assert fixed.filter.particles == 5000 and fixed.filter.altitude.range_m == (100.0, 300.0)
    assert fixed.filter.likelihood.scale is None  # each method's own likelihood scale
    assert load_suite("variable").value.altitude_m == (150.0, 500.0)
    assert load_suite("kidnap").value.kidnap_frame == 40
    sweep = load_suite("segmentation-quality").value
    assert (sweep.seeds, sweep.filter_seeds, sweep.preset) == (10, 3, "paper")
    assert sweep.segmenter_errors == (0.5, 1.0, 1.45, 2.0, 2.35, 3.1, 4.5)
    assert sweep.weightings == ("measured", "fixed")
    model = load_suite("model").value  # the recipe's epochs and input size, its data
    assert model.masks == ("simulator", "model", "model-soft")
    assert (model.seeds, model.filter_seeds, model.training.flights) == (10, 3, 16)
    assert (model.training.rate_hz, model.training.validation_length_m) == (0.0625, 10000.0)
    assert model.training.overrides() == ()


def test_grid_is_route_seeds_by_filter_seeds_by_methods() -> None:
    suite = load_suite("smoke", parse_set(["seeds=2", "filter_seeds=3"])).value
    grid = run_grid(suite)
    assert len(grid) == 2 * 3 * 2
    assert [(g.route_seed, g.filter_seed, g.method) for g in grid[:4]] == [
        (0, 0, "swa"), (0, 0, "ncc"), (0, 1, "swa"), (0, 1, "ncc"),
    ]  # fmt: skip
    assert len({(g.filter_seed, g.method) for g in grid}) == len(grid)
    one = run_grid(load_suite("smoke").value)
    assert [g.filter_seed for g in one] == [g.route_seed for g in one]


def test_the_map_comes_from_the_bundled_extract(work: Path) -> None:
    info = MapDir.open(work / "helsinki-z17" / "map")
    assert info.image_path is not None
    assert "openstreetmap:Helsinki.osm.pbf" in str(info.info.extra)


def test_bench_writes_table_ii_and_the_document_section(
    work: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Mine\n\nkept text\n")
    args = ["bench", "smoke", "--work", str(work), "--quiet", "--doc", str(doc), *TINY]
    assert main(args) == 0
    results = work / "smoke" / "results"
    with open(results / "runs.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 1
    row = rows[0]
    assert (row["method"], row["seed"], row["filter_seed"]) == ("swa", "0", "0")
    suite = load_suite("smoke", parse_set(["length_m=150"])).value
    frames = len(RouteDir.open(route_dir(work, suite, 0)).frames)
    assert int(row["frames"]) == frames and 7 <= frames <= 11  # 150 m at 10 m/s, 0.5 Hz
    assert 0.0 <= float(row["recall_at_10"]) <= 1.0
    table = (results / "table.md").read_text()
    assert "| RMSE (m) |" in table and "**SWA-PF**" in table
    text = doc.read_text()
    assert text.startswith("# Mine\n\nkept text\n")
    assert "<!-- bench:smoke:begin -->" in text and "<!-- bench:smoke:end -->" in text
    assert main(args) == 0  # a rerun replaces the section in place
    assert doc.read_text().count("<!-- bench:smoke:begin -->") == 1


# ----------------------------------------------------------------------------- scale out

TIMES = ("fitting_time_s", "finish_time_s")
GRID = parse_set(
    [
        "seeds=2",
        "methods=[swa]",
        "length_m=150",
        "filter.particles=300",
        "filter.adaptive.min_particles=100",
    ]
)


def _copy_map(work: Path, target: Path) -> Path:
    shutil.copytree(work / "helsinki-z17", target / "helsinki-z17")
    return target


def _nan_none(value: object) -> object:
    return None if isinstance(value, float) and math.isnan(value) else value


def _results(work: Path, runs: list[Run]) -> tuple[list[tuple[object, ...]], dict[str, bytes]]:
    """Each run's row without its wall-clock times (NaN as None: NaN equals no NaN, not
    even one from another process), and each trajectory.csv's bytes."""
    suite = load_suite("smoke", GRID).value
    rows = [tuple(_nan_none(v) for k, v in asdict(r).items() if k not in TIMES) for r in runs]
    folder = runs_dir(work, suite)
    trajectories = {p.parent.name: p.read_bytes() for p in folder.glob("*/trajectory.csv")}
    return rows, trajectories


@pytest.fixture(scope="module")
def serial(work: Path) -> tuple[list[tuple[object, ...]], dict[str, bytes]]:
    suite = load_suite("smoke", GRID).value
    return _results(work, run_suite(suite, work, progress=False))


def test_serial_runs_are_kept_and_skipped_on_rerun(work: Path, serial) -> None:
    suite = load_suite("smoke", GRID).value
    folder = runs_dir(work, suite)
    kept = sorted(p.parent.name for p in folder.glob("*/run.json"))
    assert kept == ["swa-r0000-f00000", "swa-r0001-f00001"]
    stamps = {p: p.stat().st_mtime_ns for p in folder.glob("*/run.json")}
    again = run_suite(suite, work, progress=False)
    assert {p: p.stat().st_mtime_ns for p in folder.glob("*/run.json")} == stamps
    assert _results(work, again) == serial
    assert len(serial[1]) == 2 and all(t.count(b"\n") >= 8 for t in serial[1].values())


def test_jobs_2_equals_serial_bit_for_bit(work: Path, tmp_path: Path, serial) -> None:
    other = _copy_map(work, tmp_path)
    runs = run_suite(load_suite("smoke", GRID).value, other, progress=False, jobs=2)
    rows, trajectories = _results(other, runs)
    assert trajectories == serial[1]
    assert rows == serial[0]


def test_an_interrupted_suite_resumes_to_the_same_result(
    work: Path, tmp_path: Path, serial, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mafs_tools.benchsuite import harness

    other = _copy_map(work, tmp_path)
    suite = load_suite("smoke", GRID).value
    stores = []
    real_store = harness.store

    def store_then_die(folder: Path, spec: RunSpec, output: object) -> None:
        if stores:
            raise KeyboardInterrupt  # killed while the second run finishes
        stores.append(spec)
        real_store(folder, spec, output)  # type: ignore[arg-type]

    monkeypatch.setattr(harness, "store", store_then_die)
    with pytest.raises(KeyboardInterrupt):
        run_suite(suite, other, progress=False)
    monkeypatch.setattr(harness, "store", real_store)
    folder = runs_dir(other, suite)
    assert sorted(p.parent.name for p in folder.glob("*/run.json")) == ["swa-r0000-f00000"]
    first = (folder / "swa-r0000-f00000" / "run.json").stat().st_mtime_ns
    resumed = run_suite(suite, other, progress=False)
    assert (folder / "swa-r0000-f00000" / "run.json").stat().st_mtime_ns == first
    assert _results(other, resumed) == serial


def test_shards_merge_into_the_unsharded_table(
    work: Path, tmp_path: Path, serial, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--seeds", "2", "--methods", "swa", "--quiet"]
    sets = ["--set", "length_m=150", "--set", "filter.particles=300"]
    sets += ["--set", "filter.adaptive.min_particles=100"]
    shards = []
    for index in range(2):
        shard = _copy_map(work, tmp_path / f"shard{index}")
        command = ["bench", "smoke", "--work", str(shard), "--shard", f"{index}/2"]
        assert main([*command, *args, *sets]) == 0
        assert (shard / "smoke" / f"results-shard-{index}-of-2" / "table.md").is_file()
        shards.append(shard)
    merged = tmp_path / "merged"
    assert main(["bench", "merge", *map(str, shards), "--out", str(merged)]) == 0
    with open(merged / "runs.csv", newline="") as handle:
        rows = [tuple(v for k, v in r.items() if k not in TIMES) for r in csv.DictReader(handle)]
    assert rows == [tuple("nan" if v is None else str(v) for v in row) for row in serial[0]]
    capsys.readouterr()
    assert main(["bench", "merge", str(shards[0]), "--out", str(tmp_path / "half")]) == 2
    err = capsys.readouterr().err
    assert "1 of 2 runs missing from the shards (first: swa-r0001-f00001)" in err


def test_a_suite_runs_on_a_local_ray_instance(work: Path, tmp_path: Path, serial) -> None:
    """The same table from a local Ray instance as from one process (``serial``). Ray is
    an optional extra: without it this is skipped, except where ``MAFS_REQUIRE_RAY=1``
    (CI installs the extra and sets it, so the test runs on every submission)."""
    if importlib.util.find_spec("ray") is None:
        if os.environ.get("MAFS_REQUIRE_RAY") == "1":
            pytest.fail("MAFS_REQUIRE_RAY=1 but Ray is not installed: pip install 'mafs[ray]'")
        pytest.skip("Ray is an optional extra: pip install 'mafs[ray]'")
    other = _copy_map(work, tmp_path)
    runs = run_suite(load_suite("smoke", GRID).value, other, progress=False, ray="local", jobs=2)
    assert _results(other, runs) == serial


# ----------------------------------------------------------------------------- quality sweep

SWEEP_SETS = [
    "zoom=17", "length_m=300", "rate_hz=0.5", "frame_width=240", "filter.particles=300",
    "filter.adaptive.min_particles=100", "filter.altitude.range_m=[150, 250]",
    "segmenter_errors=[0.5, 2, 4]", "seeds=1", "filter_seeds=1",
]  # fmt: skip
"""The segmentation-quality suite at toy size: three levels, one flight each."""
WEIGHTINGS: tuple[SemanticWeights, ...] = ("measured", "fixed")


def _sweep_suite() -> Suite:
    return load_suite("segmentation-quality", parse_set(SWEEP_SETS)).value


@pytest.fixture(scope="module")
def sweep(work: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``mafs bench segmentation-quality`` at toy size with ``--doc``: (results, doc)."""
    doc = tmp_path_factory.mktemp("doc") / "benchmarks.md"
    sets = [part for item in SWEEP_SETS for part in ("--set", item)]
    command = ["bench", "segmentation-quality", "--work", str(work), "--doc", str(doc)]
    assert main([*command, "--quiet", *sets]) == 0
    return work / "segmentation-quality" / "results", doc


def test_a_sweep_grid_is_levels_by_routes_by_methods_by_swa_weightings() -> None:
    suite = load_suite("segmentation-quality", parse_set(["seeds=2", "methods=[swa, ncc]"])).value
    grid = run_grid(suite)
    assert len(grid) == 7 * 2 * 3 * (2 + 1)  # levels x routes x filter seeds x (SWA x 2, NCC)
    assert len({spec.key for spec in grid}) == len(grid)
    assert {s.weighting for s in grid if s.method == "ncc"} == {None}
    assert grid[:3] == [
        RunSpec("swa", 0, 0, 0.5, "measured"), RunSpec("swa", 0, 0, 0.5, "fixed"),
        RunSpec("ncc", 0, 0, 0.5, None),
    ]  # fmt: skip
    assert grid[0].key == "e0.5-measured-swa-r0000-f00000"
    assert run_grid(load_suite("smoke").value)[0].key == "swa-r0000-f00000"  # plain: as before


def test_the_quality_sweep_runs_through_the_cli_a_row_per_level_and_weighting(
    sweep: tuple[Path, Path],
) -> None:
    results, doc = sweep
    with open(results / "table.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["segmenter_error"], r["semantic_weights"], r["method"]) for r in rows] == [
        (level, weighting, "swa") for level in ("0.5", "2.0", "4.0") for weighting in WEIGHTINGS
    ]
    for row in rows:
        assert float(row["runs"]) == 1.0
        assert 0.0 <= float(row["recall_at_10"]) <= 100.0
        assert 0.0 <= float(row["worst_recall_at_10"]) <= 1.0
        assert 0.0 <= float(row["false_lock_share"]) <= 1.0
        assert float(row["converged_runs"]) in (0.0, 1.0)
        assert 0.0 < float(row["mask_miou"]) < 1.0
    miou = [float(r["mask_miou"]) for r in rows[::2]]
    assert miou[0] > miou[1] > miou[2], miou  # a lower level measures a lower mIoU
    assert [float(r["mask_miou"]) for r in rows[1::2]] == miou  # both weightings: same routes
    with open(results / "runs.csv", newline="") as handle:
        assert len(list(csv.DictReader(handle))) == 6
    table = (results / "table.md").read_text()
    assert table.count("| measured |") == 3 and table.count("| fixed |") == 3
    assert f"| 4 | {miou[2]:.3f} | measured |" in table
    figure = Image.open(results / "quality.png")
    assert figure.format == "PNG" and figure.size[0] > 3 * figure.size[1] / 2
    text = doc.read_text()
    assert "](figures/segmentation-quality.png)" in text and "](quality.png)" not in text
    beside = doc.parent / "figures" / "segmentation-quality.png"
    assert beside.read_bytes() == (results / "quality.png").read_bytes()


def test_the_weighting_switches_the_class_weights(work: Path, sweep: tuple[Path, Path]) -> None:
    """A ``measured`` run weighs SWA's classes by the level's held-out validation flight, a
    ``fixed`` one by the hand-set weights: on the same flight and filter seed they give
    other estimates, and each reproduces bit for bit from the weights it names."""
    suite = _sweep_suite()
    folder = runs_dir(work, suite)
    specs = {w: RunSpec("swa", 0, 0, 4.0, w) for w in WEIGHTINGS}
    records = {w: json.loads((folder / s.key / "run.json").read_text()) for w, s in specs.items()}
    tracks = {w: (folder / s.key / "trajectory.csv").read_text() for w, s in specs.items()}
    assert [records[w]["run"]["semantic_weights"] for w in WEIGHTINGS] == list(WEIGHTINGS)
    assert "class_weights" not in records["fixed"]
    levels = route_dir(work, suite, VALIDATION_SEED, 4.0).parent
    validation = read_validation(levels / "validation.json")
    confusion = ChannelConfusion.from_uav_matrix(np.asarray(validation.confusion_matrix))
    measured = {c.name.lower(): round(w, 4) for c, w in confusion.class_weights().items()}
    assert records["measured"]["class_weights"] == measured
    hand_set = {c.name.lower(): round(DEFAULT_CLASS_WEIGHTS.get(c, 1.0), 4) for c in MODEL_CLASSES}
    assert measured != hand_set
    route = RouteDir.open(route_dir(work, suite, 0, 4.0))
    assert validation.confusion_matrix != mask_validation(route).confusion_matrix  # held out
    assert tracks["measured"] != tracks["fixed"]
    again = localize(suite, route, specs["measured"], confusion)
    assert trajectory_csv(again.estimates) == tracks["measured"]
    plain = localize(suite, route, RunSpec("swa", 0, 0, 4.0))  # no confusion matrix at all
    assert trajectory_csv(plain.estimates) == tracks["fixed"]


def test_the_bundled_levels_measure_from_about_0_9_down_to_0_3(work: Path) -> None:
    """The suite's calibration: one short flight per bundled level, the same flight at
    every level; each lower level's masks measure a lower mIoU."""
    suite = load_suite("segmentation-quality", parse_set(["zoom=17", "length_m=400"])).value
    map_dir = prepare_map(work, 17)
    miou = [
        mask_miou(simulate(suite, map_dir, route_dir(work, suite, 0, level), 0, level))
        for level in suite.segmenter_errors
    ]
    assert miou == sorted(miou, reverse=True) and len(set(miou)) == len(miou), miou
    assert 0.86 <= miou[0] <= 0.94 and 0.26 <= miou[-1] <= 0.36, miou


def test_a_level_past_the_preset_is_refused_before_any_run(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ConfigError, match="segmenter_errors lists a value twice: 1, 1"):
        load_suite("segmentation-quality", parse_set(["segmenter_errors=[1, 1]"]))
    command = ["bench", "segmentation-quality", "--work", str(work), "--quiet"]
    assert main([*command, "--set", "segmenter_errors=[0.5, 11]"]) == 2
    err = capsys.readouterr().err
    assert "segmenter error 11 makes confusion_share 1.1" in err and len(err.splitlines()) == 1
