"""``mafs train``: train SegFormer-B0 (UAV frames) or the VGG16 U-Net (satellite maps)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from mafs_tools.cli.options import (
    device_option,
    echo_json,
    json_option,
    options_object,
    out_option,
    verbosity_options,
)
from mafs_tools.cli.settings import settings_options, show
from training.config import MODEL_NAMES, RECIPE_NAMES


@click.command()
@click.argument("model", type=click.Choice(MODEL_NAMES))
@click.option(
    "--data",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Dataset folder (images/ + masks/) or route directories with labels.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="YAML config (default: the --recipe's file in training/configs/).",
)
@click.option(
    "--recipe",
    type=click.Choice(RECIPE_NAMES),
    default="paper",
    show_default=True,
    help="Installed schedule when no --config: paper (segformer_b0_uav.yaml / "
    "unet_vgg16_sat.yaml: 512 px, ImageNet weights, 250 epochs, for a GPU) or cpu "
    "(segformer_b0_cpu.yaml: SegFormer-B0 from random weights, sized for 2 CPU cores: "
    "192 px, 22 epochs at batch 4, ~8 minutes on 270 frames; docs/benchmarks.md).",
)
@settings_options("training setting, e.g. --set stages.0.epochs=2 --set input_size=256")
@out_option("Run directory: best.pt, last.pt, log.csv, config.yaml.")
@click.option(
    "--pretrained",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Initial weights (sets the config's pretrained): torchvision VGG16, Hugging Face "
    "mit-b0, a mafs checkpoint, or the paper's released model (bubbliiiing layout); the "
    "layout is detected and reported.",
)
@click.option("--resume", is_flag=True, help="Continue from OUT/last.pt exactly.")
@device_option
@json_option
@verbosity_options
def train(**params: Any) -> None:
    """Train a segmentation model with the two-stage freeze/unfreeze schedule.

    One command for one CPU, one GPU or many (torchrun --nproc-per-node N -m mafs_tools.cli.main train ...).
    Writes OUT/best.pt, last.pt, log.csv (per epoch: stage, lr, train_loss, val_miou,
    val_pixel_accuracy, seconds) and config.yaml.

    \b
    Example:
      mafs train segformer --data dataset --out runs/segformer --set stages.0.epochs=5
      mafs train segformer --recipe cpu --data dataset --out runs/cpu   # 2 CPU cores
      mafs train segformer --data dataset --out runs/segformer --resume
    """
    run_train(options_object(TrainArgs, params))


@dataclass(frozen=True)
class TrainArgs:
    """Every option of ``mafs train``, as click parsed them."""

    model: str
    data: Path
    config_path: Path | None
    recipe: str
    overrides: tuple[str, ...]
    show_config: bool
    out: Path
    pretrained: Path | None
    resume: bool
    device: str
    as_json: bool
    quiet: bool


def run_train(args: TrainArgs) -> None:
    """Configure (:func:`training.config.configure`), train and print the summary."""
    import contextlib
    import logging
    import warnings

    from mafs_tools.config import Setting
    from mafs_tools.dataset.guard import check_output_apart, output_lock
    from training.config import configure
    from training.trainer import Trainer

    options = (
        [Setting("pretrained", str(args.pretrained), "--pretrained")] if args.pretrained else []
    )
    if args.config_path is not None and args.recipe != "paper":
        raise click.UsageError("--config and --recipe name two configs: give one")
    configured = configure(
        args.config_path, args.overrides, model=args.model, options=options, recipe=args.recipe
    )
    if args.show_config:
        show(configured)
        return
    check_output_apart(args.out, [args.data, args.config_path])
    config = configured.value
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trainer = Trainer(
            config,
            args.data,
            args.out,
            None if args.device == "auto" else args.device,
            not args.quiet,
        )
    for warning in caught:
        logging.getLogger("mafs_tools.cli").warning("%s", warning.message)
    if trainer.pretrained_report is not None and trainer.dist.main:
        click.echo(f"mafs: {trainer.pretrained_report.summary()}", err=True)
    # Rank 0 writes the run (and holds its lock); the other ranks only train.
    with output_lock(args.out) if trainer.dist.main else contextlib.nullcontext():
        if args.resume:
            trainer.resume(args.out / "last.pt")
        result = trainer.fit()
    if not trainer.dist.main:
        return  # rank 0 validated, wrote and reports the run
    if args.as_json:
        echo_json(
            {
                "model": config.model,
                "epochs": result["epochs"],
                "best_miou": round(result["best_miou"], 5),
                "checkpoint": str(args.out / "best.pt"),
            }
        )
        return
    click.echo(
        f"trained {config.model} for {result['epochs']} epochs: "
        f"best validation mIoU {result['best_miou']:.4f} ({args.out / 'best.pt'})"
    )
