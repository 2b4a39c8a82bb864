from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from mafs_tools.benchsuite.figures import quality_figure
from mafs_tools.benchsuite.suites import load_suite
from mafs_tools.benchsuite.tables import (
    Run,
    markdown_table,
    summarise,
    summarise_levels,
    sweep_table,
    table_csv,
)


def _run(seed: int, filter_seed: int, recall: float, false_lock: int) -> Run:
    return Run(
        suite="hard", method="swa", seed=seed, frames=80, fitting_frame=5, fitting_time_s=1.0,
        finish_time_s=4.0, rmse_m=2.0, median_m=1.0, recall_at_10=recall,
        median_alt_error_m=3.0, median_yaw_error_deg=0.5, reconverge_frames=0,
        filter_seed=filter_seed, false_lock_frames=false_lock,
    )  # fmt: skip


def test_summary_reports_worst_run_and_false_lock_share() -> None:
    runs = [_run(r, f, 1.0, 0) for r in range(2) for f in range(3)]
    runs[4] = _run(1, 1, 0.25, 12)
    row = summarise(runs)["swa"]
    assert row["worst_recall_at_10"] == 0.25
    assert row["recall_at_10"] == pytest.approx(100 * (5 + 0.25) / 6)  # per cent
    assert row["false_lock_share"] == 12 / (6 * 80)
    assert row["runs"] == 6
    table = markdown_table(load_suite("hard").value, runs)
    assert "2 route seeds x 3 filter seeds" in table
    assert "| Worst-run Recall@10 (%) | 25.00 |" in table
    assert "| False-lock frames (%) | 2.50 |" in table


def _level_runs() -> list[Run]:
    """Two levels x two weightings x two routes: at level 3 the fixed weights lose one
    route (Recall@10 0, never converged) and the measured ones lock wrongly for 8 frames."""
    runs = []
    for error, miou in ((0.5, 0.9), (3.0, 0.45)):
        for seed in range(2):
            for weighting in ("measured", "fixed"):
                run = _run(seed, seed, 1.0, 0)
                if error == 3.0 and seed == 1 and weighting == "fixed":
                    run = replace(run, recall_at_10=0.0, fitting_frame=-1)
                if error == 3.0 and seed == 0 and weighting == "measured":
                    run = replace(run, false_lock_frames=8)
                runs.append(
                    replace(
                        run, segmenter_error=error, semantic_weights=weighting,
                        mask_miou=miou + 0.01 * seed,
                    )
                )  # fmt: skip
    return runs


def test_a_sweep_has_a_row_per_level_and_weighting_with_the_measured_miou() -> None:
    suite = load_suite("segmentation-quality").value
    runs = _level_runs()
    levels = summarise_levels(runs)
    assert list(levels) == [
        (0.5, "measured", "swa"), (0.5, "fixed", "swa"),
        (3.0, "measured", "swa"), (3.0, "fixed", "swa"),
    ]  # fmt: skip
    assert levels[(3.0, "fixed", "swa")]["recall_at_10"] == pytest.approx(50.0)
    assert levels[(3.0, "fixed", "swa")]["converged_runs"] == 0.5
    assert levels[(3.0, "measured", "swa")]["false_lock_share"] == 8 / 160
    assert levels[(3.0, "measured", "swa")]["mask_miou"] == pytest.approx(0.455)
    table = sweep_table(suite, runs, "quality.png")
    assert "2 seeds per level and weighting" in table
    assert "| 3 | 0.455 | fixed | 50.00 | 0.00 | 1.00 | 2.00 | 0.00 | 50.00 | 5.00 |" in table
    assert "| 3 | 0.455 | measured | 100.00 | 100.00 | 1.00 | 2.00 | 5.00 | 100.00 |" in table
    assert table.rstrip().endswith("](quality.png)")
    rows = table_csv(suite, runs).splitlines()
    assert rows[0].startswith("segmenter_error,semantic_weights,method,mask_miou,")
    assert len(rows) == 5 and rows[4].startswith("3.0,fixed,swa,0.455")
    assert table_csv(load_suite("hard").value, runs).splitlines()[0].startswith("method,")


def test_the_sweep_figure_is_a_png_drawn_from_the_runs() -> None:
    runs = _level_runs()
    picture = Image.open(io.BytesIO(quality_figure("sweep", summarise_levels(runs))))
    assert picture.format == "PNG" and picture.size[0] > 2 * picture.size[1]
    pixels = np.asarray(picture.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 10  # lines, not a blank canvas
    better = [replace(r, recall_at_10=1.0, fitting_frame=5) for r in runs]
    figures = [quality_figure("sweep", summarise_levels(r)) for r in (better, runs)]
    assert figures[0] != figures[1]
