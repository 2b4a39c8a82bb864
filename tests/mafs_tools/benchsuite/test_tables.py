from __future__ import annotations

import pytest

from mafs_tools.benchsuite.suites import load_suite
from mafs_tools.benchsuite.tables import Run, markdown_table, summarise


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
