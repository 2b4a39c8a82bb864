from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from localization.config import AdaptiveConfig, AltitudeConfig, FilterConfig
from localization.maps import SemanticMap
from localization.measurement.swa import swa_costs
from localization.observation import observation_from_mask
from localization.run import compass_headings, localize_route
from localization.state import Particles
from localization.types import LocalizeOptions
from mafs_tools.cli.main import main
from mafs_tools.dataset import RouteDir, read_telemetry_csv, write_telemetry_csv

FAST = FilterConfig(
    particles=3000,
    adaptive=AdaptiveConfig(min_particles=800),
    altitude=AltitudeConfig(range_m=(150.0, 250.0)),
)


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
    assert 0 <= m.fitting_frame <= 10, m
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
    perm = np.arange(len(table))[::-1]  # the truth flown backwards: a plausible flight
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


def _mask_of_another_size(route: Path) -> None:
    import cv2

    cv2.imwrite(str(route / "route" / "labels" / "000000.png"), np.zeros((100, 100), np.uint8))


def _map_without_labels(route: Path) -> None:
    (route / "map" / "label.png").unlink()


def _route_off_the_map(route: Path) -> None:
    table = read_telemetry_csv(route / "route" / "telemetry.csv")
    moved = type(table)(
        table.frame, table.time_s, table.lat - 1.0, table.lon, table.alt_m, table.yaw_deg,
        table.extra,
    )  # fmt: skip
    write_telemetry_csv(route / "route" / "telemetry.csv", moved)


def _empty_telemetry(route: Path) -> None:
    (route / "route" / "telemetry.csv").write_text("frame,time_s,lat,lon,alt_m,yaw_deg\n")


BAD_ROUTES = {
    "mask of another size": (_mask_of_another_size, ["000000.png", "does not match the camera"]),
    "map without label.png": (_map_without_labels, ["label.png"]),
    "route off the map": (_route_off_the_map, ["outside the map"]),
    "empty telemetry": (_empty_telemetry, ["no frames listed"]),
}


@pytest.mark.parametrize("case", sorted(BAD_ROUTES))
def test_a_bad_route_gives_one_clear_error(
    paper_route: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    spoil, expected = BAD_ROUTES[case]
    bad = tmp_path / "bad"
    shutil.copytree(paper_route, bad)
    spoil(bad)
    assert main(["localize", str(bad), "--masks", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert all(text in err for text in expected), err
    assert not (tmp_path / "o" / "trajectory.csv").exists()


def test_swa_needs_masks_or_a_model(
    paper_route: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["localize", str(paper_route), "--out", str(tmp_path / "o")]) == 2
    assert "--masks or --model" in capsys.readouterr().err


def test_fast_measurement_agrees_with_the_dense_formulation(paper_route: Path) -> None:
    from scipy.stats import spearmanr

    from localization import initial
    from localization.measurement.dense import dense_swa_costs

    route = RouteDir.open(paper_route)
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.6)
    mask = route.read_frame_labels(3)
    g = torch.Generator()
    g.manual_seed(0)
    pose = route.frames.pose(3)
    col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
    near = initial.prior(
        40,
        smap,
        (10.0, 1000.0),
        g,
        pose=initial.PriorPose(col=float(col), row=float(row), alt=pose.alt_m, yaw=pose.yaw_deg),
        sigma_m=40,
        sigma_alt_m=30,
        sigma_yaw_deg=20,
    )
    particles = Particles.concat([initial.uniform(40, smap, (150.0, 250.0), g), near])
    fast = swa_costs(particles, observation_from_mask(mask, route.camera, 1024), smap).numpy()
    dense = dense_swa_costs(particles, mask, route.camera, smap, view_width=200)
    assert spearmanr(fast, dense).statistic > 0.97
    assert np.mean(np.abs(fast - dense)) < 0.5


def test_fields_cache_gives_the_in_memory_trajectory(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    route = make_route("r", frames=6, seed=4)
    args = ["localize", str(route), "--masks", "--particles", "300", "--no-plots", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "ram")]) == 0
    cache = tmp_path / "cache"
    assert main([*args, "--out", str(tmp_path / "mapped"), "--fields-cache", str(cache)]) == 0
    expected = (tmp_path / "ram" / "trajectory.csv").read_bytes()
    assert expected.count(b"\n") == 7
    assert (tmp_path / "mapped" / "trajectory.csv").read_bytes() == expected
    files = sorted(cache.iterdir())
    assert [f.suffix for f in files] == [".json", ".npy", ".npy"]  # index, labels, fields
    stamps = [f.stat().st_mtime_ns for f in files]
    assert main([*args, "--out", str(tmp_path / "again"), "--fields-cache", str(cache)]) == 0
    assert [f.stat().st_mtime_ns for f in files] == stamps  # the second run mapped them
    assert (tmp_path / "again" / "trajectory.csv").read_bytes() == expected
    assert "localize.fields_cache" in (tmp_path / "again" / "localize.yaml").read_text()
    capsys.readouterr()
    inside = route / "route" / "fields"
    assert main([*args, "--out", str(tmp_path / "o"), "--fields-cache", str(inside)]) == 2
    assert "--fields-cache" in capsys.readouterr().err and not inside.exists()


def _with_odometry(root: Path, row: int, column: str, value: str) -> Path:
    """The route's telemetry with odometry columns (plausible steps), ``column`` of data
    row ``row`` (0-based) set to ``value``."""
    path = root / "route" / "telemetry.csv"
    table = read_telemetry_csv(path)
    n = len(table)
    extra = {**table.extra, "odom_forward_m": np.full(n, 10.0), "odom_right_m": np.zeros(n)}
    extra |= {"odom_dyaw_deg": np.zeros(n), "odom_dalt_m": np.zeros(n)}
    write_telemetry_csv(path, type(table).build(**{**_columns(table), "extra": extra}))
    rows = list(csv.reader(path.open()))
    rows[row + 1][rows[0].index(column)] = value
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    return root


def _columns(table: object) -> dict[str, object]:
    names = ("frame", "time_s", "lat", "lon", "alt_m", "yaw_deg")
    return {name: getattr(table, name) for name in names}


BAD_ODOMETRY = {
    "NaN step": ("odom_forward_m", "nan", "odom_forward_m: not a finite number"),
    "infinite step": ("odom_forward_m", "inf", "odom_forward_m: not a finite number"),
    "-inf turn": ("odom_dyaw_deg", "-inf", "odom_dyaw_deg: not a finite number"),
    "1e300 m step": ("odom_right_m", "1e300", "the odometry step is 1e+300 m in 1 s"),
    "a 5 km step in a second": ("odom_forward_m", "5000", "no UAV is faster than 150 m/s"),
    "a 1 km climb in a second": ("odom_dalt_m", "-1000", "odom_dalt_m -1000 m in 1 s"),
}


@pytest.mark.parametrize(("column", "value", "message"), BAD_ODOMETRY.values(), ids=BAD_ODOMETRY)
def test_odometry_no_uav_can_have_is_refused_in_one_line(
    make_route, tmp_path: Path, refused, column: str, value: str, message: str
) -> None:
    root = _with_odometry(make_route(), 2, column, value)
    args = ["localize", root, "--masks", "--particles", "300", "--out", tmp_path / "o"]
    line = refused([*args, "--quiet", "--no-plots"], [root], "telemetry.csv:4", message)
    assert line.startswith("mafs: error: ")
    assert not (tmp_path / "o").exists()


def test_first_row_odometry_may_be_empty(make_route) -> None:
    root = _with_odometry(make_route(), 0, "odom_forward_m", "")
    assert read_telemetry_csv(root / "route" / "telemetry.csv").extra["odom_forward_m"][1] == 10


@pytest.mark.parametrize(
    "prior",
    ["10,10,200,0", "61.3823,-23.5622,200,0", "-61.3823,23.5622,200,0"],
    ids=["Nigeria", "the other hemisphere", "south of the equator"],
)
def test_a_prior_off_the_map_is_refused_before_any_work(
    make_route, tmp_path: Path, refused, prior: str
) -> None:
    root = make_route()
    args = ["localize", root, "--masks", "--init", "prior", "--prior", prior]
    line = refused([*args, "--out", tmp_path / "o", "--quiet"], [root], "outside the map")
    assert str(root / "map") in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("altitude", "settings"),
    [("1e300", []), ("-100", []), ("50", []), ("400", ["--altitude-range", "100-300"])],
    ids=["1e300 m", "below ground", "under the default range", "over the range given"],
)
def test_a_prior_altitude_outside_the_range_is_refused_before_any_work(
    make_route, tmp_path: Path, refused, altitude: str, settings: list[str]
) -> None:
    root = make_route()
    pose = read_telemetry_csv(root / "route" / "telemetry.csv").pose(0)
    prior = f"{pose.lat},{pose.lon},{altitude},0"
    args = ["localize", root, "--masks", "--init", "prior", "--prior", prior, *settings]
    refused([*args, "--out", tmp_path / "o", "--quiet"], [root], "prior altitude", "range_m")
    assert not (tmp_path / "o").exists()


def test_a_run_that_never_converges_writes_strict_json(make_route, tmp_path: Path) -> None:
    root = make_route()
    out = tmp_path / "o"
    args = ["localize", str(root), "--masks", "--particles", "100", "--max-frames", "2"]
    assert main([*args, "--out", str(out), "--quiet", "--no-plots", "--json"]) == 0
    text = (out / "metrics.json").read_text()
    metrics = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in metrics.json"))
    assert metrics["fitting_frame"] == -1
    assert metrics["fitting_time_s"] is None and metrics["fitting_flight_time_s"] is None
    assert "null" in metrics["fields"]["fitting_time_s"]


def test_compass_headings_are_the_telemetrys_compass_readings(
    paper_route: Path, make_route
) -> None:
    route = RouteDir.open(paper_route)
    compass = route.frames.extra["compass_yaw_deg"]
    headings = compass_headings(route, 7.0)
    assert [h.yaw_deg if h else None for h in headings] == pytest.approx(list(compass % 360))
    assert {h.sigma_deg if h else None for h in headings} == {7.0}
    assert compass_headings(route, None) == [None] * len(route.frames)
    plain = RouteDir.open(make_route())
    assert "compass_yaw_deg" not in plain.frames.extra
    assert compass_headings(plain, 10.0) == [None] * len(plain.frames)


@pytest.mark.parametrize("sigma", [10.0, None])
def test_the_yaw_prior_keeps_every_particle_near_the_compass(
    paper_route: Path, sigma: float | None
) -> None:
    route = RouteDir.open(paper_route)
    compass = route.frames.extra["compass_yaw_deg"]
    worst: list[float] = []

    def check(index: int, particles: Particles) -> None:
        offset = torch.remainder(particles.yaw - float(compass[index]) + 180.0, 360.0) - 180.0
        worst.append(float(offset.abs().max()))

    options = LocalizeOptions(seed=0, max_frames=4, yaw_prior_deg=sigma)
    localize_route(route, FAST, options, progress=False, on_step=check)
    if sigma is None:
        assert worst[0] > 90.0  # no prior: the start searches every heading
    else:
        assert max(worst) <= 3 * sigma + 1e-3


@pytest.mark.parametrize("value", ["compass", "telemetry,abc", "telemetry,0", "telemetry,200"])
def test_a_bad_yaw_prior_is_refused_in_one_line(
    make_route, tmp_path: Path, capsys, value: str
) -> None:
    args = ["localize", str(make_route()), "--masks", "--out", str(tmp_path / "o")]
    assert main([*args, "--yaw-prior", value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--yaw-prior" in err
