from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from localization.config import (
    AdaptiveConfig,
    AltitudeConfig,
    ExploreConfig,
    FilterConfig,
    SearchConfig,
)
from localization.maps import SemanticMap
from localization.measurement.features import FeatureMap, feature_costs, match_frame
from localization.measurement.intensity import GrayMap, hist_costs, mi_costs, ncc_costs
from localization.observation import observation_from_gray
from localization.run import localize_route
from localization.state import Particles
from localization.types import LocalizeOptions
from mafs_tools.cli.main import main
from mafs_tools.dataset import RouteDir


def _perturbed(route: RouteDir, smap: SemanticMap, index: int, n: int, sigma_m: float) -> Particles:
    rng = np.random.default_rng(index)
    pose = route.frames.pose(index)
    col, row = smap.georef.lonlat_to_pixel(lon=pose.lon, lat=pose.lat)
    d = rng.normal(0, sigma_m, (n, 2)) / smap.meters_per_pixel
    d[0] = 0

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.tensor(a, dtype=torch.float32)

    yaw = np.r_[pose.yaw_deg, pose.yaw_deg + rng.normal(0, 10, n - 1)] % 360
    alt = np.r_[pose.alt_m, pose.alt_m + rng.normal(0, 10, n - 1)]
    return Particles(t(col + d[:, 0]), t(row + d[:, 1]), t(alt), t(yaw), torch.zeros(n))


def test_intensity_and_feature_baselines_prefer_the_true_pose(paper_route: Path) -> None:
    route = RouteDir.open(paper_route)
    smap = SemanticMap.build(route.map.read_labels(), route.map.georef, 0.6)
    gray_map = GrayMap.from_rgb(
        route.map.read_image(), smap.factor, smap.meters_per_pixel, smooth_m=2.0
    )
    for index in (2, 20):
        gray = cv2.cvtColor(route.read_frame(index), cv2.COLOR_RGB2GRAY)
        obs = observation_from_gray(gray, route.camera, 1024)
        particles = _perturbed(route, smap, index, 300, 40.0)
        for model in (ncc_costs, mi_costs):
            costs = model(particles, obs, gray_map).numpy()
            assert np.mean(costs[1:] > costs[0]) > 0.95, model.__name__
        hist = hist_costs(particles, obs, gray_map).numpy()
        assert np.all(np.isfinite(hist)) and hist.min() >= 0
    feature_map = FeatureMap.from_gray(gray_map.gray.to(torch.uint8).numpy())
    assert len(feature_map.points) > 1000
    frame = match_frame(
        cv2.cvtColor(route.read_frame(5), cv2.COLOR_RGB2GRAY), feature_map, route.camera.hfov_deg
    )
    assert frame is not None
    costs = feature_costs(
        _perturbed(route, smap, 5, 200, 60.0), frame, smap.meters_per_pixel
    ).numpy()
    assert ((costs >= 0) & (costs <= 1)).all()


BASELINE_MEDIAN_LIMIT_M = {"ncc": 4.0, "mi": 4.0, "orb": 4.0, "hist": 80.0}
"""Median horizontal error each baseline must stay under, tracking 8 frames of a clean
route from a prior at its first pose with 500 particles. Measured: NCC 0.20 m, MI 0.59 m,
ORB 0.82 m, histogram 51 m (a colour histogram barely changes over tens of metres, so it
drifts even on a clean route, as the paper's histogram baseline does)."""


@pytest.mark.parametrize("method", sorted(BASELINE_MEDIAN_LIMIT_M))
def test_every_baseline_tracks_a_clean_route_from_the_cli(
    clean_route: Path, tmp_path: Path, method: str
) -> None:
    start = RouteDir.open(clean_route).frames.pose(0)
    prior = f"{start.lat},{start.lon},{start.alt_m},{start.yaw_deg}"
    out = tmp_path / method
    args = ["localize", str(clean_route), "--method", method, "--out", str(out)]
    args += ["--init", "prior", "--prior", prior, "--particles", "500", "--max-frames", "8"]
    assert main([*args, "--quiet", "--no-plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 8
    assert metrics["median_m"] < BASELINE_MEDIAN_LIMIT_M[method]


@pytest.fixture(scope="module")
def kidnap_route(helsinki_map: Path, tmp_path_factory: pytest.TempPathFactory) -> RouteDir:
    """450 m at 200 m with a 500 m jump at frame 20 that the odometry does not see."""
    out = tmp_path_factory.mktemp("kidnap") / "route"
    args = ["simulate", str(helsinki_map), "--out", str(out), "--length", "450", "--quiet"]
    assert main([*args, "--frame-width", "320", "--kidnap-frame", "20", "--seed", "3"]) == 0
    return RouteDir.open(out)


def test_kidnapped_uav_reconverges(kidnap_route: RouteDir) -> None:
    # The divergence re-seeding alone (exploration off), so this tests that mechanism.
    config = FilterConfig(
        particles=4000,
        adaptive=AdaptiveConfig(min_particles=1000),
        altitude=AltitudeConfig(range_m=(150.0, 250.0)),
        search=SearchConfig(explore=ExploreConfig(share=0.0)),
    )
    # Filter seeds 0-3 re-converge 4 frames after the jump (5 when a recovery waited for
    # 3 inconsistent frames; 11-17 before the structured search).
    result = localize_route(kidnap_route, config, LocalizeOptions(seed=1), progress=False)
    assert result.scored is not None
    errors = result.scored.error_m
    assert errors[15:20].max() < 10  # localised before the jump
    assert errors[20] > 400  # the jump: 500 m the odometry did not see
    back = [i for i in range(21, len(errors)) if result.estimates[i].converged and errors[i] < 10]
    assert back and back[0] - 20 <= 5, errors[20:]


def test_a_recovery_searches_only_near_the_altitude_it_held(kidnap_route: RouteDir) -> None:
    # A wide altitude range and the default search (exploration on): while the recovery
    # (at frame 21, the second inconsistent frame) waits for a lock, its re-seed and the
    # exploration draw within recovery.altitude_ratio 1.25 of the altitude held before the
    # jump. Before, 3-24 % of the particles of frames 22-24 lay outside (seeds 0-2).
    config = FilterConfig(
        particles=4000,
        adaptive=AdaptiveConfig(min_particles=1000),
        altitude=AltitudeConfig(range_m=(100.0, 300.0)),
    )
    altitudes: dict[int, np.ndarray] = {}

    def keep(index: int, particles: Particles) -> None:
        altitudes[index] = particles.alt.numpy().copy()

    result = localize_route(
        kidnap_route, config, LocalizeOptions(seed=0), progress=False, on_step=keep
    )
    assert result.scored is not None
    errors = result.scored.error_m
    back = [i for i in range(21, len(errors)) if result.estimates[i].converged and errors[i] < 10]
    assert back and back[0] - 20 <= 5, errors[20:]
    held = result.estimates[19].alt_m
    for index in range(22, back[0] + 1):
        outside = (altitudes[index] < held / 1.25) | (altitudes[index] > held * 1.25)
        assert outside.mean() < 0.01, (index, outside.mean())


class NearestColour(torch.nn.Module):
    """Blur, then the class of the nearest prototype colour of the simulator's palette.

    Prototype scores -|x - mu|^2 in RGB (up to a per-pixel constant) are a 1x1 conv; a
    class's logit is the best score of its prototypes (several roof colours)."""

    def __init__(self) -> None:
        from mafs_tools.modelcard import IMAGENET_MEAN, IMAGENET_STD
        from mafs_tools.simulate.render import BASE_COLOURS, ROOF_COLOURS

        super().__init__()
        protos = [(int(c), rgb) for c, rgb in BASE_COLOURS.items()]
        protos += [(5, tuple(rgb)) for rgb in ROOF_COLOURS]
        mean = np.array(IMAGENET_MEAN)
        std = np.array(IMAGENET_STD)
        self.blur = torch.nn.AvgPool2d(5, 1, 2, count_include_pad=False)
        self.score = torch.nn.Conv2d(3, len(protos), 1)
        # Input x_n = (x / 255 - mean) / std, so x = 255 (std x_n + mean): the RGB score
        # 2 mu.x - mu.mu is linear in x_n.
        with torch.no_grad():
            for k, (_, rgb) in enumerate(protos):
                mu = np.asarray(rgb, dtype=np.float64)
                self.score.weight[k, :, 0, 0] = torch.tensor(510.0 * mu * std, dtype=torch.float32)
                self.score.bias[k] = float(510.0 * mu @ mean - mu @ mu)
        self.groups = [[k for k, (c, _) in enumerate(protos) if c == cls] for cls in range(7)]

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        scores = self.score(self.blur(image))
        none = scores[:, :1] * 0 - 1e4
        logits = [scores[:, g].amax(dim=1, keepdim=True) if g else none for g in self.groups]
        return torch.cat(logits, dim=1)


def _colour_model(path: Path) -> None:
    torch.onnx.export(
        NearestColour().eval(),
        (torch.zeros(1, 3, 180, 320),),
        str(path),
        input_names=["image"],
        output_names=["logits"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}},
        dynamo=False,
    )
    path.with_suffix(".json").write_text(json.dumps({"input_size": None, "schema": "mafs-uav"}))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_localize_with_an_onnx_model(paper_route: Path, tmp_path: Path) -> None:
    from mafs_tools.confusion import confusion_matrix, mean_iou
    from mafs_tools.inference import Segmenter

    model = tmp_path / "colour.onnx"
    _colour_model(model)
    route = RouteDir.open(paper_route)
    segmenter = Segmenter(model)
    matrix = np.zeros((7, 7), dtype=np.int64)
    frames = [route.read_frame(i) for i in range(0, 40, 8)]
    for i, predicted in zip(range(0, 40, 8), segmenter.segment(frames), strict=True):
        truth = cv2.imread(
            str(route.route_path / "labels_true" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED
        )
        assert predicted.shape == truth.shape
        matrix += confusion_matrix(predicted, truth)
    assert mean_iou(matrix) > 0.33  # a crude colour model, far below a trained network
    out = tmp_path / "out"
    args = [
        "localize",
        str(paper_route),
        "--model",
        str(model),
        "--out",
        str(out),
        "--particles",
        "3000",
    ]
    assert (
        main([*args, "--altitude-range", "150-250", "--quiet", "--no-plots", "--max-frames", "25"])
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fitting_frame"] >= 0, metrics
    assert metrics["median_m"] < 15, metrics
