"""A run scored once: the errors, the first converged frame, scored.csv and the metrics
all come from one Scored value."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from localization.metrics import compute_metrics
from localization.scored import SCORED_COLUMNS, score, scored_csv
from localization.trajectory import FrameEstimate
from mafs_tools.dataset import FrameTable
from mafs_tools.geo import offsets_to_lonlat

LAT0, LON0 = 60.17, 24.94


def _flight(
    offsets_east_m: list[float], converged: list[bool]
) -> tuple[list[FrameEstimate], FrameTable]:
    """Truth on a line north; each estimate ``offsets_east_m`` east of it, 5 m too high and
    10 degrees clockwise of the true yaw (355 against a true 5 wraps)."""
    n = len(offsets_east_m)
    north = np.arange(n) * 20.0
    true_lon, true_lat = offsets_to_lonlat(east_m=np.zeros(n), north_m=north, lon0=LON0, lat0=LAT0)
    truth = FrameTable.build(
        frame=[f"f{i}.jpg" for i in range(n)],
        time_s=np.arange(n) * 2.0,
        lat=true_lat,
        lon=true_lon,
        alt_m=np.full(n, 200.0),
        yaw_deg=np.full(n, 355.0),
    )
    lon, lat = offsets_to_lonlat(
        east_m=np.array(offsets_east_m), north_m=north, lon0=LON0, lat0=LAT0
    )
    points = [
        FrameEstimate(
            frame=truth.frame[i],
            time_s=float(truth.time_s[i]),
            lat=float(lat[i]),
            lon=float(lon[i]),
            alt_m=205.0,
            yaw_deg=5.0,
            converged=converged[i],
            spread_m=3.0,
            particle_count=1000,
            processing_s=0.5 * (i + 1),
        )
        for i in range(n)
    ]
    return points, truth


def test_errors_and_the_first_converged_frame_are_computed_once() -> None:
    points, truth = _flight([50.0, 30.0, 4.0, 8.0, 12.0], [False, False, True, False, True])
    scored = score(points, truth)
    assert scored.error_m == pytest.approx([50.0, 30.0, 4.0, 8.0, 12.0], abs=0.05)
    assert scored.alt_error_m.tolist() == [5.0] * 5
    assert scored.yaw_error_deg == pytest.approx([10.0] * 5)  # 5 - 355, the short way
    assert scored.fitting_frame == 2 and scored.after_convergence == slice(2, None)
    m = compute_metrics(scored)
    assert m.fitting_frame == 2 and m.frames == 5
    assert m.rmse_m == pytest.approx(math.sqrt((16 + 64 + 144) / 3), abs=0.05)
    assert m.recall_at_10 == pytest.approx(2 / 3)
    assert m.fitting_time_s == 1.5 and m.fitting_flight_time_s == 4.0
    assert m.median_alt_error_m == 5.0 and m.median_yaw_error_deg == pytest.approx(10.0)


def test_a_run_that_never_converged_is_scored_over_every_frame() -> None:
    points, truth = _flight([40.0, 20.0, 30.0], [False] * 3)
    scored = score(points, truth)
    assert scored.fitting_frame == -1 and scored.after_convergence == slice(0, None)
    m = compute_metrics(scored)
    assert m.rmse_m == pytest.approx(m.rmse_all_m) and m.recall_at_10 == 0.0
    assert math.isnan(m.fitting_time_s)


def test_scored_csv_writes_the_scored_values() -> None:
    points, truth = _flight([50.0, 3.0, 6.0], [False, True, True])
    scored = score(points, truth)
    rows = list(csv.DictReader(io.StringIO(scored_csv(scored))))
    assert tuple(rows[0]) == SCORED_COLUMNS
    assert [float(r["error_m"]) for r in rows] == [round(float(e), 3) for e in scored.error_m]
    assert [r["after_convergence"] for r in rows] == ["0", "1", "1"]
    assert rows[0]["yaw_error_deg"] == "10.00" and rows[2]["alt_error_m"] == "5.00"
