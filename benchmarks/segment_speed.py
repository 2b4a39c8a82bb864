"""Segmentation in the loop: SegFormer-B0 speed per 512 x 512 frame, int8 accuracy, and
``mafs localize --model`` end to end with and without the pipelined segmentation.

    python benchmarks/segment_speed.py [--repeats 9] [--skip-accuracy]

1. Speed (a SegFormer-B0 with 7 classes; weights do not change the time), all in this run,
   into ``results/segment_speed_512.json``: ``baseline`` = the unfolded graph in a default
   ONNX Runtime session (what ``training_speed.py`` measured before), then each step of
   the export (see ``STEPS`` and ``training/models/folded.py``) in the session
   :class:`Segmenter` opens, and ``int8`` = today's export statically quantised. Each:
   median CPU ms of a 1-thread session (robust to a loaded machine) and median wall ms at
   2 threads, interleaved repeats; then ``Segmenter.segment`` per frame with the graph's
   class ids and with NumPy's argmax. Parts 2 and 3 go into ``results/segment_speed.json``.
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


def _earlier_export(maps_ffn: bool):  # type: ignore[no-untyped-def]
    """The folded export before this step (``maps_ffn=False``): Mix-FFN on tokens, every
    upsampling to a size read from a shape; ``maps_ffn=True``: the Mix-FFN step alone."""
    import torch
    import torch.nn.functional as F
    from torch import nn

    from training.models.folded import FoldedSegFormer, _encode

    class EarlierExport(nn.Module):
        def __init__(self, folded: FoldedSegFormer) -> None:
            super().__init__()
            self.folded = folded

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            folded, head = self.folded, self.folded.decode_head
            scaled = folded.input_scaling(x)
            features = (
                _encode(folded.segformer.encoder, scaled) if maps_ffn else folded.segformer(scaled)
            )
            size = features[0].shape[-2:]
            y = head.stages[0](features[0])
            for feature, conv in zip(features[1:], head.stages[1:], strict=True):
                y = y + F.interpolate(
                    conv(feature), size=size, mode="bilinear", align_corners=False
                )
            logits = head.classifier(torch.relu(y))
            return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)

    return EarlierExport


STEPS = {
    "baseline": "unfolded export, default session",
    "session_options": "unfolded export, Segmenter's session (idle threads sleep)",
    "folded": "decode head folded (the export before this step)",
    "mix_ffn_on_maps": "+ Mix-FFN on feature maps (1x1 convs around the depthwise conv)",
    "constant_upsampling": "+ upsampling by constant factors, bias in the stage-1 conv (mafs export now)",
    "int8": "mafs export now, int8 static QDQ",
}


def speed(work: Path, repeats: int) -> dict[str, object]:
    """Each step's median 1-thread CPU ms and 2-thread wall ms of ``session.run`` on one
    512 x 512 frame, interleaved (every repeat runs every step), ratios to the baseline;
    then ``Segmenter.segment`` per frame (preprocess, model, class ids) with the graph's
    ``labels`` and with NumPy's argmax of the logits, and the input normalisation alone."""
    import cv2
    import numpy as np
    import onnxruntime as ort
    import torch

    from mafs_tools.inference import Segmenter
    from training.models import SegFormer
    from training.models.folded import FoldedSegFormer, WithLabels
    from training.quantize import quantize_int8

    torch.manual_seed(0)
    model = SegFormer(7).eval()
    folded = FoldedSegFormer(model)
    example = torch.randn(1, 3, 512, 512)
    modules = {
        "baseline": model,
        "folded": _earlier_export(maps_ffn=False)(folded),
        "mix_ffn_on_maps": _earlier_export(maps_ffn=True)(folded),
        "constant_upsampling": WithLabels(folded),
    }
    paths = {name: work / f"{name}.onnx" for name in modules}
    paths = {"baseline": paths["baseline"], "session_options": paths["baseline"], **paths}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, module in modules.items():
            labelled = isinstance(module, WithLabels)
            torch.onnx.export(
                module.eval(), (example,), str(paths[name]), input_names=["image"],
                output_names=["logits", "labels"][: 1 + labelled], opset_version=17, dynamo=False,
                dynamic_axes={"image": {0: "batch", 2: "height", 3: "width"},
                              "logits": {0: "batch", 2: "height", 3: "width"},
                              "labels": {0: "batch", 1: "height", 2: "width"}},
            )  # fmt: skip
    rng = np.random.default_rng(0)
    calibration = work / "calibration_random"
    calibration.mkdir(exist_ok=True)
    for index in range(8):
        blocks = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(calibration / f"{index}.png"), cv2.resize(blocks, (512, 512)))
    paths["int8"] = work / "constant_upsampling.int8.onnx"
    quantize_int8(
        paths["constant_upsampling"],
        paths["int8"],
        calibration,
        (512, 512),
        (0.5,) * 3,
        (0.25,) * 3,
    )
    x = rng.standard_normal((1, 3, 512, 512)).astype(np.float32)
    with torch.no_grad():
        expected = model(torch.from_numpy(x)).numpy()
    runs = {}
    rows: dict[str, dict[str, object]] = {}
    for name, path in paths.items():
        if name == "baseline":
            wide = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            wall_run = lambda s=wide: s.run(None, {"image": x})  # noqa: E731
        else:
            segmenter = Segmenter(path, threads=2)
            wall_run = lambda s=segmenter: s.run(x)  # noqa: E731
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        single = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        runs[name] = (lambda s=single: s.run(None, {"image": x}), wall_run)
        logits = single.run(None, {"image": x})[0]
        rows[name] = {
            "step": STEPS[name],
            "max_abs_logit_difference_vs_torch": float(np.abs(logits - expected).max()),
        }
    cpu: dict[str, list[float]] = {name: [] for name in runs}
    wall: dict[str, list[float]] = {name: [] for name in runs}
    for run_one, run_two in runs.values():
        run_one(), run_two()  # warm-up
    for _ in range(repeats):
        for name, (run_one, run_two) in runs.items():
            start = time.process_time()
            run_one()
            cpu[name].append(time.process_time() - start)
            start = time.perf_counter()
            run_two()
            wall[name].append(time.perf_counter() - start)
    base_cpu = statistics.median(cpu["baseline"])
    base_wall = statistics.median(wall["baseline"])
    for name, row in rows.items():
        row["one_thread_cpu_ms_median"] = round(statistics.median(cpu[name]) * 1000, 1)
        row["two_thread_wall_ms_median"] = round(statistics.median(wall[name]) * 1000, 1)
        row["cpu_ratio_vs_baseline"] = round(statistics.median(cpu[name]) / base_cpu, 3)
        row["wall_ratio_vs_baseline"] = round(statistics.median(wall[name]) / base_wall, 3)
    frame = cv2.resize(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), (512, 512))
    segmenter = Segmenter(paths["constant_upsampling"], threads=1)
    with_labels = segmenter.segment([frame])[0]
    _, graph_ms = _timed(lambda: segmenter.segment([frame]), repeats)
    segmenter.labelled = False
    _, numpy_ms = _timed(lambda: segmenter.segment([frame]), repeats)
    mean, std = segmenter.mean, segmenter.std
    _, formula_ms = _timed(
        lambda: np.ascontiguousarray(((frame / np.float32(255) - mean) / std).transpose(2, 0, 1)),
        repeats,
    )
    _, normalise_ms = _timed(lambda: segmenter.normalise([frame]), repeats)
    rows["normalise_per_frame"] = {
        "step": "input normalisation of a 512 x 512 frame: NumPy formula vs Segmenter.normalise",
        "formula_cpu_ms_median": round(formula_ms, 2),
        "normalise_cpu_ms_median": round(normalise_ms, 2),
    }
    rows["segment_per_frame"] = {
        "step": "Segmenter.segment, 1 thread: class ids from the graph vs NumPy argmax",
        "labels_from_graph_cpu_ms_median": round(graph_ms, 1),
        "numpy_argmax_cpu_ms_median": round(numpy_ms, 1),
        "same_ids": bool(np.array_equal(with_labels, segmenter.segment([frame])[0])),
    }
    rows["time_by_operator"] = _profile(paths["constant_upsampling"], x, repeats)
    return rows


def _profile(path: Path, x, repeats: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Milliseconds per frame by ONNX operator type in a 1-thread session of ``path``
    (ONNX Runtime's profiler, which adds its own overhead: compare the shares)."""
    import collections
    import json

    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.enable_profiling = True
    options.profile_file_prefix = str(path.with_suffix(""))
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    for _ in range(repeats):
        session.run(None, {"image": x})
    events = json.loads(Path(session.end_profiling()).read_text())
    total: collections.Counter[str] = collections.Counter()
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            total[event["args"]["op_name"]] += event["dur"] / 1000 / repeats
    return {op: round(ms, 2) for op, ms in total.most_common()}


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
    from localization.config import AltitudeConfig, FilterConfig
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
    config_pf = FilterConfig(particles=particles, altitude=AltitudeConfig(range_m=(100.0, 300.0)))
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
    device = f"CPU, {os.cpu_count()} cores"
    speed_512 = {"device": device, "steps": speed(work, args.repeats), "target_ms_per_frame": 60}
    report("segment_speed_512", speed_512)
    if not args.skip_accuracy:
        results: dict[str, object] = {
            "device": device,
            "accuracy_and_localisation": accuracy_and_localisation(
                work, args.epochs, args.particles
            ),
            "target_miou_drop_points": 1.0,
        }
        report("segment_speed", results)


if __name__ == "__main__":
    main()
