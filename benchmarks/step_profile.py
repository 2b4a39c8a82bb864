"""Where a tracked frame's time goes: the named steps of ``ParticleFilter.step``.

    python benchmarks/step_profile.py [--frames 60] [--particles 20000] [--keep 1,0.15]

The route of ``route_speed.py`` (320 px frames, 200 m, the Helsinki zoom-19 map) is
localised with a fixed ``--particles`` count, once per ``--keep`` share of the
coarse-to-fine weighing (``filter.likelihood.coarse_keep``; 1: dense), the runs
interleaved twice. Every named step of the frame (the measurement factory's mask
reading included) is timed with ``time.perf_counter``; the medians over the tracked
frames (the estimate converged, the frame before too) are reported per step, with the
frame's total and the share the weighing takes (issue 24, item 2).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from _common import report
from route_speed import route

STEPS = (
    ("localization.filter", "ParticleFilter", "_start"),
    ("localization.moves", "SearchMoves", "remember"),
    ("localization.filter", "ParticleFilter", "_predict"),
    ("localization.filter", "ParticleFilter", "_weigh"),
    ("localization.filter", "ParticleFilter", "_find_modes"),
    ("localization.convergence", "Convergence", "judge"),
    ("localization.filter", "ParticleFilter", "_recover"),
    ("localization.filter", "ParticleFilter", "_resample"),
    ("localization.filter", "ParticleFilter", "_explore"),
    ("localization.filter", "ParticleFilter", "_recheck"),
)
"""(module, class, method) of every named step of a frame, in order."""


@contextmanager
def timed_steps(times: dict[str, list[float]]) -> Iterator[None]:
    """Wrap every step of :data:`STEPS` so each call appends its ms to ``times[name]``;
    restores the methods after."""
    import importlib

    saved = []
    for module_name, class_name, method in STEPS:
        cls = getattr(importlib.import_module(module_name), class_name)
        original = getattr(cls, method)
        saved.append((cls, method, original))

        def wrapper(
            *args: Any, _f: Callable[..., Any] = original, _n: str = method, **kwargs: Any
        ) -> Any:
            start = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                times[_n].append(1000 * (time.perf_counter() - start))

        setattr(cls, method, wrapper)
    try:
        yield
    finally:
        for cls, method, original in saved:
            setattr(cls, method, original)


def profile_run(flight: Any, particles: int, keep: float) -> dict[str, Any]:
    """One run: per-step ms of every frame, and which frames were tracked."""
    from localization.config import AdaptiveConfig, AltitudeConfig, FilterConfig, LikelihoodConfig
    from localization.run import localize_route
    from localization.types import LocalizeOptions

    config = FilterConfig(
        particles=particles,
        adaptive=AdaptiveConfig(scheme="fixed", min_particles=particles),
        altitude=AltitudeConfig(range_m=(150.0, 250.0)),
        likelihood=LikelihoodConfig(coarse_keep=keep),
    )
    times: dict[str, list[float]] = defaultdict(list)
    with timed_steps(times):
        result = localize_route(flight, config, LocalizeOptions(), progress=False)
    estimates = result.estimates
    cumulative = [e.processing_s for e in estimates]
    frame_ms = [1000 * (b - a) for a, b in zip([0.0, *cumulative[:-1]], cumulative, strict=True)]
    tracked = [i for i in range(1, len(estimates)) if estimates[i].converged]
    tracked = [i for i in tracked if estimates[i - 1].converged]
    m = result.metrics
    return {
        "times": times,
        "frame_ms": frame_ms,
        "tracked": tracked,
        "rmse_m": float("nan") if m is None else m.rmse_m,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--keep", default="1,0.15", help="comma-separated coarse_keep shares")
    args = parser.parse_args()
    keeps = [float(k) for k in args.keep.split(",")]
    flight = route(args.frames)
    profile_run(flight, 2000, keeps[0])  # warm-up: numba compilation, caches
    runs: dict[float, list[dict[str, Any]]] = {k: [] for k in keeps}
    for _ in range(2):
        for keep in keeps:
            runs[keep].append(profile_run(flight, args.particles, keep))
    rows = {}
    for keep, found in runs.items():
        per_step: dict[str, list[float]] = defaultdict(list)
        frames: list[float] = []
        for run in found:
            for _, _, step in STEPS:
                values = run["times"][step]
                per_step[step] += [values[i] for i in run["tracked"] if i < len(values)]
            frames += [run["frame_ms"][i] for i in run["tracked"]]
        medians = {s: round(statistics.median(v), 2) for s, v in per_step.items() if v}
        total = statistics.median(frames) if frames else float("nan")
        rows[f"keep_{keep:g}"] = {
            "tracked_frames": len(frames),
            "frame_ms_median": round(total, 2),
            "steps_ms_median": medians,
            "weigh_share": round(medians.get("_weigh", 0.0) / total, 3) if frames else None,
            "rmse_m": [round(r["rmse_m"], 2) for r in found],
        }
    report(
        "step_profile_cpu",
        {"particles": args.particles, "frames": args.frames, "runs": rows},
    )


if __name__ == "__main__":
    main()
