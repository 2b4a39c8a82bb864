"""Segmentation in the loop: SegFormer-B0 speed per 512 x 512 frame, int8 accuracy, and
``mafs localize --model`` end to end with and without the pipelined segmentation.

    python benchmarks/segment_speed.py [--repeats 9] [--skip-accuracy]

1. Speed (a SegFormer-B0 with 7 classes; weights do not change the time), all in this run:
   ``baseline`` = the unfolded graph in a default ONNX Runtime session (what
   ``training_speed.py`` measured before), ``folded`` = the export ``mafs export`` now
   writes (decode head folded, see ``training/models/folded.py``) in the session
   :class:`Segmenter` opens, ``int8`` = that export statically quantised. Each: median
   wall ms with the default threads, and median CPU ms on one thread (robust to a
   loaded machine).
2. Accuracy: a SegFormer-B0 trained briefly (``--epochs`` at 256 x 256) on a simulated
   route, exported fp32 and int8 (calibrated on the training frames); mIoU of both on
   the frames of another simulated route (held out), against its true labels.
3. Localisation on a demo-like route (zoom 18, paper preset, 200 m, 5,000 particles,
   uniform initialisation) with the fp32 and int8 models, and frames/s end to end
   (decode + segment + filter) with the segmentation prefetched in a worker thread
   and without.

Target (issue 13): <= 60 ms per 512 x 512 frame on 2 CPU cores; int8 mIoU within 1 point.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

from _common import HELSINKI, report, work_dir


def _timed(fn, repeats: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Median wall and CPU (this process, all threads) milliseconds of ``fn()``."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall) * 1000, statistics.median(cpu) * 1000


def speed(work: Path, repeats: int) -> dict[str, object]:
    import numpy as np
    import onnxruntime as ort
    import torch

    from mafs_tools.inference import Segmenter
    from training.models import SegFormer
    from training.models.folded import FoldedSegFormer
    from training.quantize import quantize_int8

    torch.manual_seed(0)
    model = SegFormer(7).eval()
    example = torch.randn(1, 3, 512, 512)
    paths = {"baseline": work / "baseline.onnx", "folded": work / "folded.onnx"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, module in (("baseline", model), ("folded", FoldedSegFormer(model))):
            torch.onnx.export(
                module, (example,), str(paths[name]), input_names=["image"], output_names=["logits"],
                dynamic_axes={n: {0: "batch", 2: "height", 3: "width"} for n in ("image", "logits")},
                opset_version=17, dynamo=False,
            )  # fmt: skip
    rng = np.random.default_rng(0)
    calibration = work / "calibration_random"
    calibration.mkdir(exist_ok=True)
    import cv2

    for index in range(8):
        blocks = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(calibration / f"{index}.png"), cv2.resize(blocks, (512, 512)))
    paths["int8"] = work / "folded.int8.onnx"
    quantize_int8(paths["folded"], paths["int8"], calibration, (512, 512), (0.5,) * 3, (0.25,) * 3)
    x = rng.standard_normal((1, 3, 512, 512)).astype(np.float32)
    rows: dict[str, object] = {}
    for name, path in paths.items():
        if name == "baseline":
            session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            run = lambda s=session: s.run(None, {"image": x})  # noqa: E731
        else:
            segmenter = Segmenter(path)
            run = lambda s=segmenter: s.run(x)  # noqa: E731
        wall, _ = _timed(run, repeats)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        single = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        _, cpu = _timed(lambda s=single: s.run(None, {"image": x}), repeats)
        rows[name] = {"wall_ms_median": round(wall, 1), "one_thread_cpu_ms_median": round(cpu, 1)}
    base = rows["baseline"]
    for name in ("folded", "int8"):
        row = rows[name]
        row["wall_ratio_vs_baseline"] = round(row["wall_ms_median"] / base["wall_ms_median"], 3)
        row["cpu_ratio_vs_baseline"] = round(
            row["one_thread_cpu_ms_median"] / base["one_thread_cpu_ms_median"], 3
        )
    return rows


def _simulate(map_dir: Path, out: Path, seed: int, length: float, rate: float) -> Path:
    from mafs_tools.cli.main import main

    if not (out / "manifest.json").is_file():
        args = ["simulate", str(map_dir), "--out", str(out), "--length", str(length), "--quiet"]
        args += ["--seed", str(seed), "--rate", str(rate), "--force", "--no-map-image"]
        assert main(args) == 0
    return out


def _miou(segmenter, route_dir: Path) -> float:  # type: ignore[no-untyped-def]
    import cv2
    import numpy as np

    from mafs_tools.dataset import RouteDir
    from mafs_tools.simulate.disagreement import confusion_matrix, mean_iou

    route = RouteDir.open(route_dir)
    matrix = np.zeros((7, 7), dtype=np.int64)
    for index in range(len(route.frames)):
        stem = Path(route.frames.frame[index]).stem
        truth = cv2.imread(str(route.route_path / "labels_true" / f"{stem}.png"), -1)
        matrix += confusion_matrix(segmenter.segment([route.read_frame(index)])[0], truth)
    return mean_iou(matrix)


def accuracy_and_localisation(work: Path, epochs: int, particles: int) -> dict[str, object]:
    from localization.filter import FilterConfig
    from localization.run import localize_route
    from localization.types import LocalizeOptions
    from mafs_tools.cli.main import main
    from mafs_tools.dataset import RouteDir
    from mafs_tools.inference import Segmenter
    from training.config import StageConfig, TrainConfig
    from training.export import export, export_int8
    from training.trainer import Trainer

    map_dir = work / "z18" / "map"
    if not (map_dir / "label.png").is_file():
        assert main(["osm", str(HELSINKI), "--map", str(map_dir), "--zoom", "18", "--force"]) == 0
    train_route = _simulate(map_dir, work / "z18" / "train", 1, 2000.0, 0.5)
    held_out = _simulate(map_dir, work / "z18" / "held_out", 2, 1000.0, 0.5)
    demo = _simulate(map_dir, work / "z18" / "demo", 0, 2000.0, 0.2)
    run_dir = work / "z18" / "model"
    config = TrainConfig(
        model="segformer",
        input_size=256,
        stages=[StageConfig("unfrozen", epochs, 8, False)],
        lr=1e-3,
        seed=0,
    )
    start = time.perf_counter()
    if not (run_dir / "best.pt").is_file():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Trainer(config, train_route, run_dir, device="cpu").fit()
    train_s = time.perf_counter() - start
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fp32 = export(run_dir / "best.pt", "onnx")
    int8 = export_int8(fp32, train_route / "route")  # the training frames
    results: dict[str, object] = {
        "training": f"{epochs} epochs at 256x256 on {len(RouteDir.open(train_route).frames)} frames",
        "training_seconds": round(train_s, 0),
        "held_out_frames": len(RouteDir.open(held_out).frames),
    }
    miou = {}
    for name, path in (("fp32", fp32.path), ("int8", int8)):
        miou[name] = _miou(Segmenter(path), held_out)
        results[f"miou_{name}_held_out"] = round(miou[name], 4)
    results["miou_int8_minus_fp32_points"] = round(100 * (miou["int8"] - miou["fp32"]), 2)

    route = RouteDir.open(demo)
    config_pf = FilterConfig(particles=particles, altitude_range_m=(100.0, 300.0))
    options = LocalizeOptions()
    for name, path, prefetch in (
        ("fp32", fp32.path, True),
        ("int8", int8, True),
        ("int8_serial", int8, False),
    ):
        segmenter = Segmenter(path)
        masks = segmenter.route_masks(route, prefetch=prefetch)
        start = time.perf_counter()
        result = localize_route(route, config_pf, options, masks=masks, progress=False)
        seconds = time.perf_counter() - start
        getattr(masks, "close", lambda: None)()
        m = result.metrics
        results[f"localize_{name}"] = {
            "frames": len(result.estimates),
            "frames_per_s_end_to_end": round(len(result.estimates) / seconds, 2),
            "rmse_m": None if m is None else round(m.rmse_m, 1),
            "median_m": None if m is None else round(m.median_m, 1),
            "recall_at_10": None if m is None else round(m.recall_at_10, 3),
            "fitting_frame": None if m is None else m.fitting_frame,
        }
    fps = results["localize_int8"]["frames_per_s_end_to_end"]  # type: ignore[index]
    serial = results["localize_int8_serial"]["frames_per_s_end_to_end"]  # type: ignore[index]
    results["pipelined_speedup"] = round(fps / serial, 2)
    results["demo_route"] = (
        f"zoom 18 Helsinki, paper preset, 2 km at 200 m, {len(route.frames)} frames, "
        f"{particles} particles, uniform initialisation, 100-300 m"
    )
    return results


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--particles", type=int, default=5000)
    parser.add_argument("--skip-accuracy", action="store_true")
    args = parser.parse_args()
    import os

    work = work_dir() / "segment"
    work.mkdir(exist_ok=True)
    results: dict[str, object] = {
        "device": f"CPU, {os.cpu_count()} cores",
        "speed_512": speed(work, args.repeats),
    }
    report("segment_speed", results)  # the speed part now, in case the rest is cut short
    if not args.skip_accuracy:
        results["accuracy_and_localisation"] = accuracy_and_localisation(
            work, args.epochs, args.particles
        )
    results["target_ms_per_frame"] = 60
    results["target_miou_drop_points"] = 1.0
    report("segment_speed", results)


if __name__ == "__main__":
    main()
