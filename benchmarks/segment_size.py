"""The segmentation input size the localiser needs (issue 24 item 3): SegFormer-B0 ms per
frame at 512 / 384 / 256 / 192 / 128 px input, fp32 and int8 (static QDQ, per-channel
weights), 1 and 2 ONNX Runtime threads; and whether a smaller input costs any
localisation accuracy.

    python benchmarks/segment_size.py [--sizes 512,384,256,192,128] [--seeds 5] [--repeats 9]
                                      [--model RUN/best.pt --calibration DIR --val ROUTE,...]

1. **Speed** (a random SegFormer-B0, 7 classes: weights do not change the time): each
   size's export (what ``mafs export`` writes: the folded graph with the ``labels``
   output) and its int8 twin, timed interleaved (every repeat runs every option):
   ``Segmenter.segment`` of a 960 x 540 frame (resize, normalise, model, class ids back
   at the frame's size), median wall ms with 2 threads and with 1, and the CPU ms of the
   1-thread run.
2. **Localisation** on ``--seeds`` fixed200 flights (the suite's settings: paper preset,
   200 m, 5,000 particles, global initialisation, SWA) simulated at 960 x 540 px: the
   route's masks as they are (``native``), then as an ideal segmenter at input S would
   give them: the class one-hot area-resampled to S/4 x S/4 (SegFormer's decoder
   resolution), bilinearly upsampled to S x S (its logits' upsampling), argmax, then
   nearest back to the frame (as ``Segmenter`` does). Per size: RMSE, median, Recall@10
   (every frame and the worst run), false-lock frames, and the resolution ceiling of the
   masks (the same resampling of the true view, mIoU against the true view).
3. With ``--model`` (a checkpoint of ``mafs train``, e.g. ``train_recipe.py``'s): its
   export at its own input size, fp32 and int8 (calibrated on ``--calibration``), mIoU on
   the ``--val`` routes' true views (flights the model was not trained on), and those
   routes localised (fixed200's filter settings) on the model's masks of their RGB frames,
   beside the same routes on the simulator's masks.

Results: ``benchmarks/results/segment_size.json`` (a part skipped with ``--skip-*`` keeps its last
measured figures).
Target (issue 24): <= 50 ms per frame at the default input with localisation accuracy
unchanged.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from _common import REPO, report, work_dir

PARTS = ("speed", "localisation", "model")
"""The results' parts, one per measurement (a run with --skip-* keeps the others' last)."""
FRAME = (960, 540)
"""Width, height of the flights' frames, px (a 4K frame downscaled by 4)."""


def _export(work: Path, size: int) -> tuple[Path, Path]:
    """The fp32 and int8 ONNX exports of a random SegFormer-B0 at ``size`` x ``size``,
    each with its model card (the files ``mafs export`` writes)."""
    import cv2
    import torch

    from mafs_tools.modelcard import ModelCard, write_model_card
    from training.export import MEAN, STD
    from training.models import SegFormer
    from training.models.folded import FoldedSegFormer, WithLabels
    from training.quantize import quantize_int8

    fp32, int8 = work / f"segformer_{size}.onnx", work / f"segformer_{size}.int8.onnx"
    if fp32.is_file() and int8.is_file():
        return fp32, int8
    torch.manual_seed(0)
    module = WithLabels(FoldedSegFormer(SegFormer(7).eval())).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module, (torch.randn(1, 3, size, size),), str(fp32), input_names=["image"],
            output_names=["logits", "labels"], opset_version=17, dynamo=False,
            dynamic_axes={"image": {0: "batch"}, "logits": {0: "batch"}, "labels": {0: "batch"}},
        )  # fmt: skip
    card = ModelCard(model="segformer", format="onnx", file=fp32.name, input_size=(size, size),
                     mean=MEAN, std=STD, num_classes=7, schema="mafs-uav")  # fmt: skip
    write_model_card(fp32, card)
    rng = np.random.default_rng(0)
    calibration = work / "calibration_random"
    calibration.mkdir(exist_ok=True)
    for index in range(8):
        blocks = rng.integers(0, 256, (32, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(calibration / f"{index}.png"), cv2.resize(blocks, FRAME))
    quantize_int8(fp32, int8, calibration, (size, size), MEAN, STD)
    write_model_card(int8, replace(card, file=int8.name))
    return fp32, int8


def speed(work: Path, sizes: list[int], repeats: int) -> list[dict[str, object]]:
    """Part 1: median ms per 960 x 540 frame of every size x precision x thread count."""
    from mafs_tools.inference import Segmenter

    frame = np.random.default_rng(1).integers(0, 256, (FRAME[1], FRAME[0], 3), dtype=np.uint8)
    options: dict[tuple[int, str], dict[int, Segmenter]] = {}
    for size in sizes:
        fp32, int8 = _export(work, size)
        for precision, path in (("fp32", fp32), ("int8", int8)):
            options[(size, precision)] = {t: Segmenter(path, threads=t) for t in (2, 1)}
    wall: dict[tuple[int, str, int], list[float]] = {}
    cpu: dict[tuple[int, str], list[float]] = {}
    for by_threads in options.values():
        for segmenter in by_threads.values():
            segmenter.segment([frame])  # warm-up
    for _ in range(repeats):
        for (size, precision), by_threads in options.items():
            for threads, segmenter in by_threads.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                segmenter.segment([frame])
                wall.setdefault((size, precision, threads), []).append(time.perf_counter() - start)
                if threads == 1:
                    cpu.setdefault((size, precision), []).append(time.process_time() - start_cpu)
    base = statistics.median(wall[(sizes[0], "fp32", 2)])
    rows = []
    for size, precision in options:
        two = statistics.median(wall[(size, precision, 2)])
        rows.append(
            {
                "input_px": size,
                "precision": precision,
                "wall_ms_2_threads": round(two * 1000, 1),
                "wall_ms_1_thread": round(statistics.median(wall[(size, precision, 1)]) * 1000, 1),
                "cpu_ms_1_thread": round(statistics.median(cpu[(size, precision)]) * 1000, 1),
                f"ratio_vs_{sizes[0]}_fp32_2_threads": round(two / base, 3),
            }
        )
    return rows


def ideal_segmenter_ids(labels: np.ndarray, size: int) -> np.ndarray:
    """(H, W) uint8 class ids as an ideal SegFormer at ``size`` x ``size`` input gives them:
    one-hot area-resampled to the decoder's 1/4 resolution, bilinear to ``size``, argmax,
    nearest back to (H, W). Ids outside 0..6 (ignore) stay where they are."""
    import cv2

    height, width = labels.shape
    classes = 7
    scores = np.empty((classes, size, size), dtype=np.float32)
    for c in range(classes):  # OpenCV resizes at most 4 channels at a time
        quarter = cv2.resize((labels == c).astype(np.float32), (size // 4, size // 4),
                             interpolation=cv2.INTER_AREA)  # fmt: skip
        scores[c] = cv2.resize(quarter, (size, size), interpolation=cv2.INTER_LINEAR)
    ids = scores.argmax(axis=0).astype(np.uint8)
    out = cv2.resize(ids, (width, height), interpolation=cv2.INTER_NEAREST)
    return np.where(labels < classes, out, labels).astype(np.uint8)


def _suite(seeds: int):  # type: ignore[no-untyped-def]
    from mafs_tools.benchsuite.suites import load_suite

    return load_suite(
        "fixed200", overrides=[f"seeds={seeds}", "methods=[swa]", f"frame_width={FRAME[0]}"]
    ).value


def _routes(work: Path, seeds: int) -> list[Path]:
    from mafs_tools.benchsuite import harness

    suite = _suite(seeds)
    map_dir = harness.prepare_map(work, suite.zoom, None, suite.map)
    return [
        harness.simulate(suite, map_dir, harness.route_dir(work, suite, seed), seed).root
        for seed in range(seeds)
    ]


def _variant(route: Path, out: Path, remask) -> Path:  # type: ignore[no-untyped-def]
    """A copy of ``route`` at ``out`` whose ``labels/`` are ``remask(frame_stem)``."""
    from mafs_tools.dataset.labels import write_label_png
    from mafs_tools.dataset.layout import RouteLayout

    if (out / "manifest.json").is_file():
        return out
    staging = out.with_name(out.name + ".part")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(route, staging, symlinks=True, copy_function=os.link)  # hard links
    layout = RouteLayout.at(staging)
    for mask in sorted(layout.labels_dir.glob("*.png")):
        write_label_png(mask, remask(mask.stem))  # atomic: replaces the link, not the file
    shutil.rmtree(out, ignore_errors=True)
    staging.rename(out)
    return out


def _localise(
    routes: list[Path], segmenter=None, soft: bool = False, weights: str = "measured"
) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """SWA with fixed200's settings on each of ``routes`` (filter seed = route index): on
    the routes' masks, or on ``segmenter``'s masks of their frames (``soft``: its class
    probabilities; ``weights``: the class weights measured from its card's confusion
    matrix, or fixed)."""
    from localization.measurement.swa import validation_confusion
    from localization.run import localize_route
    from mafs_tools.benchsuite import harness
    from mafs_tools.dataset import RouteDir

    suite = _suite(len(routes))
    runs = []
    for seed, path in enumerate(routes):
        route = RouteDir.open(path)
        spec = harness.RunSpec("swa", seed, seed * suite.filter_seeds)
        if segmenter is None:
            result = harness.localize(suite, route, spec)
        else:
            options = replace(suite.localize, method="swa", seed=spec.filter_seed,
                              soft_masks=soft, semantic_weights=weights)  # fmt: skip
            result = localize_route(
                route, suite.filter, options, progress=False,
                masks=segmenter.route_masks(route, prefetch=False, soft=soft),
                confusion=validation_confusion(segmenter.card.validation),
            )  # fmt: skip
        runs.append(harness.score_run(suite, route, spec, result))
    frames = sum(r.frames for r in runs)
    return {
        "rmse_m_median_of_runs": round(statistics.median(r.rmse_m for r in runs), 2),
        "median_m_median_of_runs": round(statistics.median(r.median_m for r in runs), 2),
        "recall_at_10_mean": round(statistics.mean(r.recall_at_10 for r in runs), 4),
        "recall_at_10_worst_run": round(min(r.recall_at_10 for r in runs), 4),
        "fitting_frame_median": statistics.median(r.fitting_frame for r in runs),
        "false_lock_frames_share": round(sum(r.false_lock_frames for r in runs) / frames, 5),
        "runs": [r.__dict__ for r in runs],
    }


def _miou(pairs) -> float:  # type: ignore[no-untyped-def]
    from mafs_tools.confusion import confusion_matrix, mean_iou

    total = np.zeros((7, 7), dtype=np.int64)
    for predicted, true in pairs:
        total += confusion_matrix(predicted, true)
    return round(float(mean_iou(total)), 4)


def localisation(work: Path, sizes: list[int], seeds: int) -> list[dict[str, object]]:
    """Part 2: the fixed200 flights on their masks at each ideal-segmenter size."""
    from mafs_tools.dataset.atomic import atomic_write_json
    from mafs_tools.dataset.labels import read_label_png
    from mafs_tools.dataset.layout import RouteLayout

    routes = _routes(work, seeds)
    done = work / f"rows-{seeds}"
    done.mkdir(exist_ok=True)

    def cached(name: str, compute) -> dict[str, object]:  # type: ignore[no-untyped-def]
        path = done / f"{name}.json"  # a finished row is kept: a rerun resumes
        if not path.is_file():
            atomic_write_json(path, compute())
        row = json.loads(path.read_text())
        print(name, {k: v for k, v in row.items() if k != "runs"}, flush=True)
        return row

    rows = [cached("native", lambda: {"input_px": "native", **_localise(routes)})]
    for size in sizes:
        variants, pairs = [], []
        for route in routes:
            layout = RouteLayout.at(route)

            def remask(stem: str, layout=layout, size=size) -> np.ndarray:  # type: ignore[no-untyped-def]
                return ideal_segmenter_ids(read_label_png(layout.label_path(stem)), size)

            variants.append(_variant(route, work / "sizes" / f"{route.name}-{size}", remask))
            for true_path in sorted(layout.true_labels_dir.glob("*.png"))[::4]:
                true = read_label_png(true_path)
                pairs.append((ideal_segmenter_ids(true, size), true))
        row = {"input_px": size, "ceiling_miou": _miou(pairs)}
        rows.append(
            cached(str(size), lambda row=row, variants=variants: {**row, **_localise(variants)})
        )
    return rows


def model_rows(
    work: Path, checkpoint: Path, calibration: Path, val: list[Path]
) -> list[dict[str, object]]:
    """Part 3: a trained model's fp32 and int8 exports: mIoU on the ``val`` routes' true
    views, and those routes localised on the model's masks (argmax or soft; class weights
    measured from its card or fixed) beside the same routes on the simulator's masks."""
    import cv2

    from mafs_tools.dataset.labels import read_label_png
    from mafs_tools.dataset.layout import RouteLayout
    from mafs_tools.inference import Segmenter
    from training.export import export, export_int8

    out = work / "model" / "best.onnx"
    out.parent.mkdir(parents=True, exist_ok=True)
    result = export(checkpoint, "onnx", out)
    int8 = export_int8(result, calibration)
    rows: list[dict[str, object]] = [{"masks": "simulator (paper preset)", **_localise(val)}]
    variants = {
        "fp32": [("argmax", "fixed"), ("argmax", "measured"), ("soft", "measured"),
                 ("soft", "fixed")],
        "int8": [("argmax", "measured")],
    }  # fmt: skip
    for precision, path in (("fp32", out), ("int8", int8)):
        segmenter = Segmenter(path, threads=2)
        pairs = []
        for route in val:
            layout = RouteLayout.at(route)
            for true_path in sorted(layout.true_labels_dir.glob("*.png")):
                image = cv2.imread(str(layout.frame_path(true_path.stem + ".jpg")))
                ids = segmenter.segment([cv2.cvtColor(image, cv2.COLOR_BGR2RGB)])[0]
                pairs.append((ids, read_label_png(true_path)))
        miou = _miou(pairs)
        for masks, weights in variants[precision]:
            rows.append(
                {
                    "masks": f"model {precision}, {masks}, {weights} weights",
                    "input_px": list(segmenter.input_size or ()),
                    "val_miou": miou,
                    **_localise(val, segmenter, soft=masks == "soft", weights=weights),
                }
            )
            print(rows[-1]["masks"], {k: v for k, v in rows[-1].items() if k != "runs"}, flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="512,384,256,192,128")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--skip-localisation", action="store_true")
    parser.add_argument("--model", type=Path, help="a mafs train checkpoint (best.pt)")
    parser.add_argument("--calibration", type=Path, help="frames to calibrate its int8 on")
    parser.add_argument("--val", default="", help="routes (comma-separated) for its mIoU")
    parser.add_argument("--work", type=Path, default=work_dir() / "segment_size")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    args.work.mkdir(parents=True, exist_ok=True)
    results: dict[str, object] = {"frame_px": list(FRAME)}
    if not args.skip_speed:
        results["speed"] = speed(args.work, sizes, args.repeats)
        for row in results["speed"]:  # type: ignore[attr-defined]
            print(row)
    if not args.skip_localisation:
        results["localisation"] = localisation(args.work, sizes, args.seeds)
    if args.model is not None:
        if args.calibration is None:
            parser.error("--model needs --calibration")
        val = [Path(p) for p in args.val.split(",") if p]
        results["model"] = model_rows(args.work, args.model, args.calibration, val)
    kept = REPO / "benchmarks" / "results" / "segment_size.json"
    if kept.is_file():  # the parts skipped this time stay as the last run measured them
        previous = json.loads(kept.read_text())
        results = {k: v for k, v in previous.items() if k in PARTS} | results
    report("segment_size", results)


if __name__ == "__main__":
    main()
