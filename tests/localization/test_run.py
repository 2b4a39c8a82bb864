from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from localization.filter import FilterConfig
from localization.maps import SemanticMap
from localization.models.measurement.swa import swa_costs
from localization.observation import observation_from_mask
from localization.run import localize_route
from localization.state import Particles
from localization.types import LocalizeOptions
from mafs_tools.cli.main import main
from mafs_tools.dataset import RouteDir, read_telemetry_csv, write_telemetry_csv

FAST = FilterConfig(particles=3000, min_particles=800, altitude_range_m=(150.0, 250.0))


@pytest.fixture(scope="module")
def clean_route(helsinki_map: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("clean") / "r"
    args = [
        "simulate",
        str(helsinki_map),
        "--out",
        str(out),
        "--preset",
        "clean",
        "--length",
        "200",
    ]
    assert main([*args, "--frame-width", "320", "--quiet", "--seed", "4"]) == 0
    return out


def test_true_pose_scores_best_among_perturbed_poses(clean_route: Path) -> None:
    route = RouteDir.open(clean_route)
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, resolution_m=0.6)
    rng = np.random.default_rng(0)
    for index in (0, 5, 10):
        obs = observation_from_mask(route.read_frame_labels(index), route.camera, samples=2048)
        pose = route.frames.pose(index)
        col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
        n = 400
        d_xy = rng.normal(0, 15, (n, 2)) / smap.meters_per_pixel
        cols = np.concatenate([[col], col + d_xy[:, 0]])
        rows = np.concatenate([[row], row + d_xy[:, 1]])
        alts = np.concatenate([[pose.alt_m], pose.alt_m + rng.normal(0, 20, n)])
        yaws = np.concatenate([[pose.yaw_deg], pose.yaw_deg + rng.normal(0, 10, n)])
        t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
        particles = Particles(t(cols), t(rows), t(alts), t(yaws) % 360, torch.zeros(n + 1))
        costs = swa_costs(particles, obs, smap).numpy()
        assert costs[0] < 0.2  # clean: every sample point lands on its own class
        assert costs[0] <= costs[1:].min() + 1e-6
        assert np.mean(costs[1:] > costs[0] + 0.5) > 0.9


def test_global_localisation_converges_on_simulated_flight(paper_route: Path) -> None:
    result = localize_route(
        RouteDir.open(paper_route), FAST, LocalizeOptions(seed=1), progress=False
    )
    m = result.metrics
    assert m is not None
    # One-mode convergence (issue 12) declares later than the old rule: frame 18 measured
    # here against <= 10 before; see issue 12's note. Still bounded so a regression fails.
    assert 0 <= m.fitting_frame <= 20, m
    assert m.rmse_m < 6.0, m
    assert m.recall_at_10 > 0.9, m
    assert m.median_yaw_error_deg < 3.0, m
    assert result.odometry_source == "odometry columns"


def test_same_seed_same_trajectory(paper_route: Path) -> None:
    options = LocalizeOptions(seed=3, max_frames=12)
    a = localize_route(RouteDir.open(paper_route), FAST, options, progress=False).estimates
    b = localize_route(RouteDir.open(paper_route), FAST, options, progress=False).estimates
    assert [(e.lat, e.lon, e.alt_m, e.yaw_deg) for e in a] == [
        (e.lat, e.lon, e.alt_m, e.yaw_deg) for e in b
    ]


def test_estimate_ignores_ground_truth_columns(paper_route: Path, tmp_path: Path) -> None:
    copy = tmp_path / "shuffled"
    shutil.copytree(paper_route, copy)
    (copy / "manifest.json").unlink()
    table = read_telemetry_csv(copy / "route" / "telemetry.csv")
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(table))
    shuffled = type(table)(
        table.frame,
        table.time_s,
        table.lat[perm],
        table.lon[perm],
        table.alt_m[perm],
        table.yaw_deg[perm],
        table.extra,
    )
    write_telemetry_csv(copy / "route" / "telemetry.csv", shuffled)
    options = LocalizeOptions(seed=2, max_frames=10)
    original = localize_route(RouteDir.open(paper_route), FAST, options, progress=False).estimates
    moved = localize_route(RouteDir.open(copy), FAST, options, progress=False).estimates
    assert [(e.lat, e.lon, e.alt_m, e.yaw_deg) for e in original] == [
        (e.lat, e.lon, e.alt_m, e.yaw_deg) for e in moved
    ]


def test_cli_writes_every_output(paper_route: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    args = ["localize", str(paper_route), "--masks", "--out", str(out), "--particles", "2000"]
    assert (
        main([*args, "--altitude-range", "150-250", "--quiet", "--max-frames", "15", "--json"]) == 0
    )
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert len(rows) == 15
    assert list(rows[0]) == [
        "frame",
        "time_s",
        "lat",
        "lon",
        "alt_m",
        "yaw_deg",
        "converged",
        "spread_m",
        "modes",
        "top_two_ratio",
        "inconsistent",
    ]
    assert all(int(r["modes"]) >= 0 and 0 <= float(r["top_two_ratio"]) <= 1 for r in rows)
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "rmse_m",
        "median_m",
        "recall_at_10",
        "fitting_frame",
        "fitting_time_s",
        "finish_time_s",
    ):
        assert key in metrics
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert (out / "error.png").stat().st_size > 5_000
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["fitting_frame"] == metrics["fitting_frame"]
    assert printed["rmse_all_m"] == pytest.approx(metrics["rmse_all_m"], abs=0.006)
    assert metrics["method"] == "swa" and metrics["label"] == "SWA-PF (route masks)"
    assert "after convergence" in metrics["fields"]["rmse_m"]
    scored = list(csv.DictReader((out / "scored.csv").open()))
    truth = read_telemetry_csv(paper_route / "route" / "telemetry.csv")
    assert [r["frame"] for r in scored] == [r["frame"] for r in rows]
    assert np.allclose([float(r["true_lat"]) for r in scored], truth.lat[:15], atol=1e-8)
    errors = np.array([float(r["error_m"]) for r in scored])
    after = np.array([r["after_convergence"] == "1" for r in scored])
    assert after.sum() == 15 - max(metrics["fitting_frame"], 0)
    assert np.sqrt(np.mean(errors[after] ** 2)) == pytest.approx(metrics["rmse_m"], abs=1e-2)
    assert np.sqrt(np.mean(errors**2)) == pytest.approx(metrics["rmse_all_m"], abs=1e-2)
    # The readable summary names both RMSEs.
    assert main([*args, "--altitude-range", "150-250", "--quiet", "--max-frames", "15"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("SWA-PF (route masks): RMSE ")
    assert "after convergence" in line and "all frames" in line


def test_bad_input_gives_clear_errors(paper_route: Path, tmp_path: Path, capsys) -> None:
    import cv2

    bad = tmp_path / "bad"
    shutil.copytree(paper_route, bad)
    # A mask whose size does not match the camera.
    cv2.imwrite(str(bad / "route" / "labels" / "000000.png"), np.zeros((100, 100), np.uint8))
    assert main(["localize", str(bad), "--masks", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "000000.png" in err and "does not match the camera" in err
    # A map without label.png.
    shutil.copytree(paper_route, tmp_path / "nolabel")
    (tmp_path / "nolabel" / "map" / "label.png").unlink()
    assert (
        main(
            [
                "localize",
                str(tmp_path / "nolabel"),
                "--masks",
                "--out",
                str(tmp_path / "o"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "label.png" in capsys.readouterr().err
    # A route outside the map.
    far = tmp_path / "far"
    shutil.copytree(paper_route, far)
    table = read_telemetry_csv(far / "route" / "telemetry.csv")
    moved = type(table)(
        table.frame,
        table.time_s,
        table.lat - 1.0,
        table.lon,
        table.alt_m,
        table.yaw_deg,
        table.extra,
    )
    write_telemetry_csv(far / "route" / "telemetry.csv", moved)
    assert main(["localize", str(far), "--masks", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "outside the map" in capsys.readouterr().err
    # Empty telemetry.
    (far / "route" / "telemetry.csv").write_text("frame,time_s,lat,lon,alt_m,yaw_deg\n")
    assert main(["localize", str(far), "--masks", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "no frames listed" in capsys.readouterr().err
    # Neither --masks nor --model.
    assert main(["localize", str(paper_route), "--out", str(tmp_path / "o")]) == 2


def test_fast_measurement_agrees_with_the_dense_formulation(paper_route: Path) -> None:
    from scipy.stats import spearmanr

    from localization import init
    from localization.models.measurement.dense import dense_swa_costs

    route = RouteDir.open(paper_route)
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.6)
    mask = route.read_frame_labels(3)
    g = torch.Generator()
    g.manual_seed(0)
    pose = route.frames.pose(3)
    col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
    near = init.prior(
        40,
        smap,
        (10.0, 1000.0),
        g,
        pose=init.PriorPose(col=float(col), row=float(row), alt=pose.alt_m, yaw=pose.yaw_deg),
        sigma_m=40,
        sigma_alt_m=30,
        sigma_yaw_deg=20,
    )
    particles = Particles.concat([init.uniform(40, smap, (150.0, 250.0), g), near])
    fast = swa_costs(particles, observation_from_mask(mask, route.camera, 1024), smap).numpy()
    dense = dense_swa_costs(particles, mask, route.camera, smap, view_width=200)
    assert spearmanr(fast, dense).statistic > 0.97
    assert np.mean(np.abs(fast - dense)) < 0.5
