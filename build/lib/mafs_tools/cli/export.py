"""``mafs export``: checkpoint -> ONNX or TorchScript, checked against PyTorch."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("checkpoint", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--format", "fmt", type=click.Choice(["onnx", "torchscript"]), default="onnx", show_default=True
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
def export(checkpoint: Path, fmt: str, out: Path | None, tolerance: float) -> None:
    """Export CHECKPOINT (dynamic batch and size) and verify it reproduces PyTorch."""
    from training.export import export as run_export

    result = run_export(checkpoint, fmt, out, tolerance)
    click.echo(
        f"wrote {result.path}: output equals PyTorch within {result.max_abs_difference:.2e} "
        f"(tolerance {result.tolerance:.0e})"
    )
