"""Train a recipe on a data folder and export its best epoch to ONNX, resumably: what
``mafs train`` then ``mafs export`` do, in one call (the ``model`` bench suite's model).

The run lives in ``OUT/run/`` (``last.pt`` after every epoch, ``best.pt`` at the best
validation); a call after an interruption resumes from ``last.pt`` exactly, or, when that
file cannot be resumed (another config, a damaged file), starts afresh. The export,
``OUT/best.onnx`` and its model card, is written from ``best.pt`` once training ends.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

from mafs_tools.errors import MafsError
from training.config import segformer_recipe
from training.export import export
from training.trainer import Trainer

RUN_FOLDER = "run"
MODEL_FILE = "best.onnx"


def train_and_export(
    data: Path,
    out: Path,
    recipe: str = "cpu",
    overrides: Sequence[str] = (),
    progress: bool = True,
) -> Path:
    """Train SegFormer ``recipe`` (its YAML, then the ``KEY=VALUE`` ``overrides``) on the
    dataset folder ``data`` on the CPU, export ``best.pt`` to ``out/best.onnx`` (model
    card beside it, carrying the best epoch's validation confusion matrix); returns it."""
    config = segformer_recipe(recipe, overrides)
    run = out / RUN_FOLDER
    trainer = Trainer(config, data, run, device="cpu", progress=progress)
    if (run / "last.pt").is_file():
        try:
            trainer.resume(run / "last.pt")
        except MafsError:  # not this config's run, or damaged: start afresh
            shutil.rmtree(run)
            trainer = Trainer(config, data, run, device="cpu", progress=progress)
    trainer.fit()
    return export(run / "best.pt", "onnx", out / MODEL_FILE).path
