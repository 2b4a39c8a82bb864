"""``mafs export``: checkpoint -> ONNX or TorchScript, checked against PyTorch."""

from __future__ import annotations

from pathlib import Path

import click

from mafs_tools.cli.options import json_option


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
    type=float,
    default=1e-4,
    show_default=True,
    help="Largest allowed difference from PyTorch.",
)
@json_option
def export(checkpoint: Path, fmt: str, out: Path | None, tolerance: float, as_json: bool) -> None:
    """Export CHECKPOINT (dynamic batch and size) and verify it reproduces PyTorch.

    \b
    Example:
      mafs export runs/segformer/best.pt --format onnx   # -> runs/segformer/best.onnx
    """
    from training.export import export as run_export

    result = run_export(checkpoint, fmt, out, tolerance)
    if as_json:
        import json

        click.echo(
            json.dumps(
                {
                    "out": str(result.path),
                    "max_abs_difference": result.max_abs_difference,
                    "tolerance": result.tolerance,
                }
            )
        )
        return
    click.echo(
        f"wrote {result.path}: output equals PyTorch within {result.max_abs_difference:.2e} "
        f"(tolerance {result.tolerance:.0e})"
    )
