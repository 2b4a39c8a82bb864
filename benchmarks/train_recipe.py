"""The CPU recipe (issue 20): val mIoU of SegFormer-B0 from random weights against minutes
of training on 2 CPU cores, on ~250 simulated paper-preset frames, validated on held-out
flights (other simulation seeds).

    python benchmarks/train_recipe.py NAME [--config FILE] [--set KEY=VALUE ...] [--minutes 8]
        [--train-flights N] [--rate FPS]

Data (made once, cached in the work folder): the bundled Helsinki extract as a zoom-17
map, two 2.5 km training flights (seeds 1, 2; 0.5 frames/s: 252 frames; ``--train-flights
N``: seeds 1..N, 126 frames each; ``--rate FPS``: frames per second of the training flights,
so 8 flights at 0.125 are the same 252 frames from four times as many places) and two 1.2 km
validation flights (seeds 100, 101: 122 frames), all paper preset at 200 m; training reads
``labels_true/`` (what an annotator would draw). Minutes are the process's CPU seconds / 2
(on a shared machine wall time says nothing), counted over the training epochs only;
validation every ``val_every`` epochs; ``best.pt`` of the run in the work folder's
``runs/NAME/``. Default config: ``--recipe cpu``
(training/configs/segformer_b0_cpu.yaml). Results: ``benchmarks/results/train_recipe_NAME.json``
and one line per validation on stdout.
"""

from __future__ import annotations

import argparse
import json
import resource
import warnings
from pathlib import Path

from _common import REPO, report, run_mafs, work_dir

VAL_SEEDS = (100, 101)


def flights(work: Path, train_flights: int = 2, rate: float = 0.5) -> tuple[list[Path], list[Path]]:
    """The training flights (seeds 1..``train_flights``, ``rate`` frames/s) and the
    validation flights (0.5 frames/s), simulated once into ``work``."""
    train_seeds = tuple(range(1, train_flights + 1))
    map_dir = work / "map"
    if not (map_dir / "label.png").is_file():
        pbf = REPO / "data" / "osm" / "Helsinki.osm.pbf"
        run_mafs(["osm", str(pbf), "--map", str(map_dir), "--zoom", "17", "--force"])
    routes = []
    plan = [*((s, 2500, rate) for s in train_seeds), *((s, 1200, 0.5) for s in VAL_SEEDS)]
    for seed, length, fps in plan:
        route = work / (f"s{seed}" if fps == 0.5 else f"s{seed}-r{fps:g}")
        if not (route / "manifest.json").is_file():
            args = ["simulate", str(map_dir), "--out", str(route), "--preset", "paper"]
            run_mafs([*args, "--seed", str(seed), "--length", str(length), "--rate", f"{fps:g}"])
        routes.append(route)
    return routes[: len(train_seeds)], routes[len(train_seeds) :]


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name")
    parser.add_argument("--config", type=Path)
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument("--minutes", type=float, default=8.0, help="2-core minutes to stop at")
    parser.add_argument("--work", type=Path, default=work_dir() / "train_recipe")
    parser.add_argument(
        "--train-flights", type=int, default=2, help="2.5 km training flights (126 frames each)"
    )
    parser.add_argument(
        "--rate", type=float, default=0.5, help="frames per second of the training flights"
    )
    args = parser.parse_args()
    if not 1 <= args.train_flights <= 99:
        parser.error("--train-flights must be 1..99")
    if not 0.01 <= args.rate <= 5:
        parser.error("--rate must be 0.01..5 frames per second")
    warnings.filterwarnings("ignore")
    import torch

    import training.trainer as trainer_module
    from training.config import load_config
    from training.data import _route_samples

    torch.set_num_threads(2)
    train_routes, val_routes = flights(args.work, args.train_flights, args.rate)
    splits = {
        "train": [s for r in train_routes for s in _route_samples(r)],
        "val": [s for r in val_routes for s in _route_samples(r)],
    }
    trainer_module.discover = lambda root: splits  # held-out flights, not every 5th frame
    config = load_config(args.config, args.overrides, model="segformer", recipe="cpu")
    trainer = trainer_module.Trainer(
        config, REPO, args.work / "runs" / args.name, device="cpu", progress=False
    )
    rows: list[dict[str, object]] = []
    spent = [0.0]
    train_epoch = trainer.train_epoch

    def timed_epoch() -> float:  # training CPU time only, not validation
        start = cpu_seconds()
        loss = train_epoch()
        spent[0] += cpu_seconds() - start
        return loss

    trainer.train_epoch = timed_epoch  # type: ignore[method-assign]
    while trainer.epoch < config.total_epochs and spent[0] / 120 < args.minutes:
        before = len(trainer.history)
        trainer.fit(stop_after=1)  # validates every val_every epochs, keeps best.pt
        row = trainer.history[before]
        if "val_miou" in row or spent[0] / 120 >= args.minutes:
            if "val_miou" not in row:  # stopped by the budget between validations
                row["val_miou"] = round(trainer.validate().miou, 5)
            rows.append(
                {
                    "epoch": row["epoch"],
                    "minutes": round(spent[0] / 120, 2),
                    "train_loss": row["train_loss"],
                    "val_miou": row["val_miou"],
                    "val_iou": row.get("val_iou"),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    report(
        f"train_recipe_{args.name}",
        {
            "config": config.to_dict(),
            "train_frames": len(splits["train"]),
            "val_frames": len(splits["val"]),
            "best_val_miou": max(float(str(r["val_miou"])) for r in rows),
            "validations": rows,
        },
    )


if __name__ == "__main__":
    main()
