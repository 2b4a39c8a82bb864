"""``mafs export``: checkpoint -> ONNX or TorchScript, checked against PyTorch."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import FiniteFloat, echo_json, json_option

INT8_CALIBRATION_IMAGES = 32
"""Calibration images of ``--quantize int8`` (spread evenly over the folder)."""


@click.command()
@click.argument("checkpoint", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["onnx", "torchscript"]),
    default="onnx",
    show_default=True,
    help="ONNX (for ONNX Runtime, mafs localize --model) or TorchScript.",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Output file (default: beside the checkpoint).",
)
@click.option(
    "--tolerance",
    type=FiniteFloat(0.0, low_open=True),
    default=1e-4,
    show_default=True,
    help="Largest allowed difference from PyTorch.",
)
@click.option(
    "--quantize",
    type=click.Choice(["int8"]),
    help="Also write an int8 statically quantised ONNX model (NAME.int8.onnx).",
)
@click.option(
    "--calibration",
    type=click.Path(path_type=Path),
    help="Folder of frames (.png/.jpg) to calibrate --quantize on (a few dozen suffice).",
)
@json_option
def export(
    checkpoint: Path,
    fmt: str,
    out: Path | None,
    tolerance: float,
    quantize: str | None,
    calibration: Path | None,
    as_json: bool,
) -> None:
    """Export CHECKPOINT (dynamic batch and size) and verify it reproduces PyTorch.

    CHECKPOINT is a mafs training checkpoint (best.pt) or a whole model's state dict
    (.pth/.pt/.safetensors) in a known layout, e.g. the paper's released SegFormer-B0 or
    U-Net (bubbliiiing layout): the model kind and class count are read from its keys.

    \b
    Example:
      mafs export runs/segformer/best.pt --format onnx   # -> runs/segformer/best.onnx
      mafs export best.pt --quantize int8 --calibration route/route   # + best.int8.onnx
    """
    from training.export import export as run_export

    if quantize is not None and fmt != "onnx":
        raise click.BadParameter("--quantize needs --format onnx", param_hint="--quantize")
    if quantize is not None and calibration is None:
        raise click.BadParameter(
            "--quantize int8 needs --calibration DIR (frames like those to segment)",
            param_hint="--calibration",
        )
    if calibration is not None and not calibration.is_dir():
        raise click.BadParameter(f"{calibration}: not a directory", param_hint="--calibration")
    if quantize is not None and calibration is not None:
        from training.quantize import check_calibration

        check_calibration(calibration, INT8_CALIBRATION_IMAGES)  # before any work
    result = run_export(checkpoint, fmt, out, tolerance)
    int8 = None
    if quantize is not None and calibration is not None:
        from training.export import export_int8

        int8 = export_int8(result, calibration, INT8_CALIBRATION_IMAGES)
    if as_json:
        echo_json(
            {
                "out": str(result.path),
                "max_abs_difference": result.max_abs_difference,
                "tolerance": result.tolerance,
                "source": result.source,
                "int8": None if int8 is None else str(int8),
            }
        )
        return
    click.echo(f"read {checkpoint}: {result.source}")
    click.echo(
        f"wrote {result.path}: output equals PyTorch within {result.max_abs_difference:.2e} "
        f"(tolerance {result.tolerance:.0e})"
    )
    if int8 is not None:
        click.echo(f"wrote {int8} (int8, calibrated on {calibration})")
