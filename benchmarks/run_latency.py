"""``mafs run`` in real time: frame -> fix latency, frames dropped, and how honest the
claimed accuracy is.

    python benchmarks/run_latency.py [--particles 20000] [--frames 60] [--rate 5]
                                     [--model best.onnx --zoom 17 --frame-width 480]

A ``--frames``-frame paper-preset flight at 200 m over the Helsinki zoom-19 map (320 px
frames, ``--rate`` frames a second), replayed by ``mafs run``'s library loop
(:func:`mafs_tools.online.session.run_session`) at 1x and 2x its real rate with a
SegFormer-B0 ONNX model (512 x 512 input, weights trained one epoch: the time does not
depend on them; ``--model``: an exported model instead, e.g. the CPU recipe's, with the
flight over the map it was trained on, ``--zoom``) segmenting every frame in the worker
thread, ``--particles`` particles,
a fixed count. Latency is from the frame's arrival to its fix being sent (p50/p95 over
every frame after the first ``--settle`` fixes, whose global search is not real-time,
and over all). Then the claimed horizontal accuracy is checked against the truth on
``--seeds`` more replays of other flights (route masks, every frame): the share of
valid fixes whose true error is within the accuracy they claim.

Targets (issue 23): p50 <= 150 ms, p95 <= 250 ms at 20,000 particles with a model on
2 cores; claimed accuracy covers the true error >= 90 % of the time.
"""

from __future__ import annotations

import argparse
import threading
import warnings
from pathlib import Path

import numpy as np
from _common import HELSINKI, report, run_mafs, work_dir


def _flight(
    work: Path, seed: int, frames: int, rate: float, zoom: int = 19, width: int = 320
) -> Path:
    """A paper-preset flight at 200 m and 10 m/s over the Helsinki map at ``zoom``."""
    map_dir = work / f"z{zoom}" / "map"
    if not (map_dir / "label.png").is_file():
        run_mafs(["osm", str(HELSINKI), "--map", str(map_dir), "--zoom", str(zoom), "--force"])
    name = f"run_paper_{seed}_{frames}_{rate:g}" + ("" if width == 320 else f"_w{width}")
    out = work / f"z{zoom}" / name
    if not (out / "manifest.json").is_file():
        length = 10.0 * frames / rate  # 10 m/s
        run_mafs(["simulate", str(map_dir), "--out", str(out), "--length", str(length),
                  "--rate", str(rate), "--frame-width", str(width), "--quiet", "--force",
                  "--seed", str(seed), "--preset", "paper", "--altitude", "200"])  # fmt: skip
    return out


def _model(work: Path, route: Path) -> Path:
    from training.config import StageConfig, TrainConfig
    from training.export import export
    from training.trainer import Trainer

    run_dir = work / "run_latency_model"
    onnx = run_dir / "best.onnx"
    if not onnx.is_file():
        config = TrainConfig(model="segformer", input_size=512,
                             stages=[StageConfig("unfrozen", 1, 4, False)], lr=1e-3, seed=0)  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Trainer(config, route, run_dir, device="cpu").fit()
            export(run_dir / "best.pt", "onnx")
    return onnx


def _job(
    route: Path, particles: int, speed: float | None, model: Path | None, frames: int | None = None
) -> object:
    from localization.config import AdaptiveConfig, AltitudeConfig, FilterConfig
    from localization.types import LocalizeOptions
    from mafs_tools.online.session import OnlineJob

    config = FilterConfig(
        particles=particles,
        adaptive=AdaptiveConfig(scheme="fixed", min_particles=particles),
        altitude=AltitudeConfig(range_m=(150.0, 250.0)),
    )
    return OnlineJob(source=str(route), config=config, options=LocalizeOptions(max_frames=frames),
                     masks=model is None, model=model, speed=speed)  # fmt: skip


def _latency(route: Path, particles: int, speed: float, model: Path | None, settle: int) -> dict:
    """One paced replay of ``route``: with ``model`` segmenting every frame, or (None) the
    route's own masks, which time the filter alone."""
    from mafs_tools.online.session import run_session, summary

    run, _, _ = run_session(_job(route, particles, speed, model), threading.Event(), progress=False)  # type: ignore[arg-type]
    steady = np.array(run.counters.latencies_s[settle:]) * 1000
    figures = summary(run)
    errors = _fix_errors_m(route, run.fixes)
    return {
        "speed": speed,
        "masks": "model" if model is not None else "route masks (no segmentation)",
        "processed": figures["frames_processed"],
        "dropped": figures["frames_dropped"],
        "drop_rate": round(figures["drop_rate"], 3),
        "p50_ms_all": round(figures["latency_ms_p50"], 1),
        "p95_ms_all": round(figures["latency_ms_p95"], 1),
        "p50_ms_steady": round(float(np.median(steady)), 1) if len(steady) else None,
        "p95_ms_steady": round(float(np.quantile(steady, 0.95)), 1) if len(steady) else None,
        "valid_fixes": figures["valid_fixes"],
        "valid_fix_error_m_median": round(float(np.median(errors)), 2) if len(errors) else None,
        "valid_fix_error_m_max": round(float(np.max(errors)), 2) if len(errors) else None,
    }


def _fix_errors_m(route: Path, fixes: list) -> np.ndarray:  # type: ignore[type-arg]
    """True horizontal error of each valid fix, metres (scoring only, after the run)."""
    from localization.scored import horizontal_errors_m
    from mafs_tools.dataset import RouteDir

    truth = RouteDir.open(route).frames
    valid = [fix for fix in fixes if fix.valid]
    if not valid:
        return np.zeros(0)
    index = np.array([fix.sequence for fix in valid])
    return horizontal_errors_m(
        lat=np.array([fix.lat for fix in valid]), lon=np.array([fix.lon for fix in valid]),
        true_lat=truth.lat[index], true_lon=truth.lon[index],
    )  # fmt: skip


def _calibration(work: Path, seeds: int, frames: int, particles: int) -> dict:
    from localization.scored import horizontal_errors_m
    from mafs_tools.dataset import RouteDir
    from mafs_tools.online.session import run_session

    covered = claimed = 0
    ratios: list[float] = []
    for seed in range(1, seeds + 1):
        route = _flight(work, 100 + seed, frames, 1.0)
        job = _job(route, particles, None, None)
        run, _, _ = run_session(job, threading.Event(), progress=False)  # type: ignore[arg-type]
        truth = RouteDir.open(route).frames
        for fix in run.fixes:
            if not fix.valid:
                continue
            error = float(horizontal_errors_m(
                lat=np.array([fix.lat]), lon=np.array([fix.lon]),
                true_lat=truth.lat[fix.sequence : fix.sequence + 1],
                true_lon=truth.lon[fix.sequence : fix.sequence + 1],
            )[0])  # fmt: skip
            claimed += 1
            covered += error <= fix.accuracy_m
            ratios.append(error / fix.accuracy_m)
    return {
        "routes": seeds,
        "valid_fixes": claimed,
        "covered_share": round(covered / claimed, 4) if claimed else None,
        "error_over_accuracy_p50": round(float(np.median(ratios)), 3) if ratios else None,
        "error_over_accuracy_p90": round(float(np.quantile(ratios, 0.9)), 3) if ratios else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--rate", type=float, default=5.0)
    parser.add_argument("--settle", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--model", type=Path, help="an exported ONNX model (default: a "
                        "SegFormer-B0 at 512 x 512 trained one epoch here)")  # fmt: skip
    parser.add_argument("--zoom", type=int, default=19, help="zoom of the flight's map")
    parser.add_argument("--frame-width", type=int, default=320)
    parser.add_argument("--skip-calibration", action="store_true")
    parser.add_argument("--report", default="run_latency", help="results file name")
    args = parser.parse_args()
    work = work_dir()
    route = _flight(work, 7, args.frames, args.rate, args.zoom, args.frame_width)
    # The default model: one batch of training, the weights do not change the time.
    model = args.model or _model(work, _flight(work, 8, 4, 1.0))
    from mafs_tools.modelcard import read_model_card
    from mafs_tools.online.session import run_session

    warm = _job(route, args.particles, None, model, frames=3)  # JIT and the map's fields
    run_session(warm, threading.Event(), progress=False)  # type: ignore[arg-type]
    runs = [_latency(route, args.particles, speed, model, args.settle) for speed in (1.0, 2.0)]
    runs.append(_latency(route, args.particles, 1.0, None, args.settle))
    results = {
        "particles": args.particles,
        "frames": args.frames,
        "rate_hz": args.rate,
        "zoom": args.zoom,
        "frame_width": args.frame_width,
        "model": str(model),
        "model_input_px": list(read_model_card(model).input_size or ()),
        "runs": runs,
    }
    if not args.skip_calibration:
        results["calibration"] = _calibration(work, args.seeds, 40, 5000)
    report(args.report, results)


if __name__ == "__main__":
    main()
