"""The suite harness: library calls only, package data, the run grid, Table II."""

from __future__ import annotations

import csv
import importlib.util
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest

from mafs_tools.benchsuite.harness import (
    RunSpec,
    prepare_map,
    route_dir,
    run_grid,
    run_suite,
    runs_dir,
)
from mafs_tools.benchsuite.suites import SUITE_NAMES, load_suite
from mafs_tools.benchsuite.tables import Run
from mafs_tools.cli.main import main
from mafs_tools.config import parse_set
from mafs_tools.dataset import MapDir, RouteDir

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
        "repetitive-free-altitude", "repetitive-barometer", "smoke",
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


def _results(work: Path, runs: list[Run]) -> tuple[list[tuple[object, ...]], dict[str, bytes]]:
    """Each run's row without its wall-clock times, and each trajectory.csv's bytes."""
    suite = load_suite("smoke", GRID).value
    rows = [tuple(v for k, v in asdict(r).items() if k not in TIMES) for r in runs]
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
    assert rows == [tuple(str(v) for v in row) for row in serial[0]]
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
