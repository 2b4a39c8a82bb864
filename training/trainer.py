"""The training loop: two-stage freeze schedule, validation, checkpoints, exact resume.

One command for one CPU, one GPU or many: under ``torchrun`` (``WORLD_SIZE`` > 1) the
model is wrapped in DistributedDataParallel, data is sharded by DistributedSampler, and
rank 0 validates, logs and writes checkpoints.

With ``ema_decay`` > 0 an exponential moving average of the weights (:mod:`training.ema`)
follows every optimiser step; validation, the best epoch and the checkpoints' ``model`` are
the average's, the training model's own weights are kept beside it for resume.

A checkpoint holds the model, optimizer, scheduler, AMP scaler, epoch, best score,
config and RNG state; data order and augmentation are seeded per epoch, so resuming
from ``last.pt`` continues exactly as if the run had not stopped.
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from mafs_tools.confusion import SegmentationScores
from mafs_tools.dataset.atomic import atomic_write_text
from mafs_tools.dataset.layout import TRAINING_LOG
from mafs_tools.errors import CheckpointError
from training.config import TrainConfig, completed, dump
from training.data import SegmentationDataset, class_weights, discover
from training.ema import WeightAverage, checkpoint_weights, restore_weights
from training.losses import segmentation_loss
from training.metrics import scores, update_confusion
from training.models.checkpoints import read_resume_checkpoint, save_checkpoint
from training.models.factory import (
    build_model_with_report,
    open_pretrained,
    with_pretrained_variant,
)

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter


def set_encoder_frozen(model: nn.Module, frozen: bool) -> None:
    """Freeze (or unfreeze) the encoder's parameters; frozen BatchNorm layers stay in eval
    mode so their running statistics do not move either."""
    encoder = model.get_submodule("encoder")
    for parameter in encoder.parameters():
        parameter.requires_grad_(not frozen)
    for module in encoder.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.train(not frozen and model.training)


def cosine_lambda(total_steps: int, warmup_steps: int) -> Callable[[int], float]:
    """Learning-rate factor per step: linear warm-up, then a cosine down to 0."""

    def factor(step: int) -> float:
        if warmup_steps and step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
        return 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))

    return factor


@dataclass
class Distributed:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _distributed() -> Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return Distributed(dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0")))


def datasets(
    config: TrainConfig, data: str | Path
) -> tuple[SegmentationDataset, SegmentationDataset]:
    """The training and validation sets of the folder ``data``, their masks checked."""
    splits = discover(data)
    train_set = SegmentationDataset(
        splits["train"],
        config.input_size,
        True,
        config.seed,
        config.num_classes,
        config.sampling,
        (config.scale_min, config.scale_max),
        config.rotate_deg,
    )
    val_set = SegmentationDataset(
        splits["val"],
        config.input_size,
        False,
        config.seed,
        config.num_classes,
        config.sampling,
    )
    train_set.check_masks()
    val_set.check_masks()
    return train_set, val_set


def _sync_batch_norm(
    config: TrainConfig, model: nn.Module, dist: Distributed, device: torch.device
) -> nn.Module:
    """``model`` with SyncBatchNorm when ``config.sync_bn`` asks for it across CUDA ranks
    (on CPU it warns and keeps per-process BatchNorm)."""
    if config.sync_bn and dist.world > 1:
        if device.type == "cuda":
            return nn.SyncBatchNorm.convert_sync_batchnorm(model)
        warnings.warn(
            "sync_bn needs CUDA devices; BatchNorm stays per-process on CPU", stacklevel=2
        )
    return model


def write_training_log(run_dir: Path, history: list[dict[str, Any]]) -> None:
    """``run_dir/log.csv``: one row per epoch of ``history`` (epoch, stage, lr, train_loss,
    val_miou, val_pixel_accuracy, seconds), written atomically."""
    keys = ["epoch", "stage", "lr", "train_loss", "val_miou", "val_pixel_accuracy", "seconds"]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, keys, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(run_dir / TRAINING_LOG, buffer.getvalue())


class ScalarBoard:
    """Per-epoch scalars to TensorBoard (``folder``) when the ``tensorboard`` package is
    installed; nothing otherwise."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._writer: SummaryWriter | None = None
        self._checked = False

    def write(self, row: dict[str, Any]) -> None:
        """``train_loss``, ``val_miou``, ``val_pixel_accuracy`` and ``lr`` of a history row
        (those it has), at step ``row["epoch"]``."""
        if not self._checked:
            self._checked = True
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                return
            self._writer = SummaryWriter(str(self.folder))
        if self._writer is not None:
            for key in ("train_loss", "val_miou", "val_pixel_accuracy", "lr"):
                if key in row:
                    self._writer.add_scalar(key, row[key], row["epoch"])


class Trainer:
    """Runs a :class:`TrainConfig` on a data folder, writing into ``run_dir``."""

    def __init__(
        self,
        config: TrainConfig,
        data: str | Path,
        run_dir: str | Path,
        device: str | None = None,
        progress: bool = True,
    ) -> None:
        weights = open_pretrained(config) if config.pretrained else None
        self.config = config = with_pretrained_variant(config, weights)
        self.run_dir = Path(run_dir)
        self.progress = progress
        """Show the per-epoch progress bar (``mafs train --quiet``: no bar)."""
        self._board = ScalarBoard(self.run_dir / "tensorboard")
        self.dist = _distributed()
        if device is None:
            device = f"cuda:{self.dist.local_rank}" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        torch.manual_seed(config.seed)
        self.train_set, self.val_set = datasets(config, data)
        model, self.pretrained_report = build_model_with_report(config, weights)
        self.model = _sync_batch_norm(config, model.to(self.device), self.dist, self.device)
        self.average = WeightAverage(self.model, config.ema_decay) if config.ema_decay else None
        """The weights' moving average (``ema_decay`` > 0), else None."""
        self.weights = (
            class_weights(self.train_set, config.num_classes).to(self.device)
            if config.class_weights
            else None
        )
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        steps = sum(self._steps_per_epoch(s.batch_size) * s.epochs for s in config.stages)
        warmup = int(config.warmup_epochs * self._steps_per_epoch(config.stages[0].batch_size))
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, cosine_lambda(steps, warmup)
        )
        self.amp = config.amp and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.epoch = 0
        self.best = -1.0
        self.best_validation: dict[str, Any] | None = None
        """The best epoch's validation: ``epoch``, ``miou``, ``class_iou`` and its
        ``confusion_matrix`` (rows = truth, columns = prediction), for the model card."""
        self.history: list[dict[str, Any]] = []
        self.wrapped: nn.Module = self.model
        self._trainable: tuple[bool, ...] | None = None

    def _wrap(self) -> None:
        """(Re)build the DistributedDataParallel wrapper whenever the set of trainable
        parameters changed (a stage froze or unfroze the encoder): DDP registers its
        gradient hooks for the parameters that require grad when it is built, so a wrapper
        from one stage would wait forever for the frozen encoder's gradients in the next."""
        if self.dist.world <= 1:
            return
        trainable = tuple(p.requires_grad for p in self.model.parameters())
        if trainable != self._trainable:
            self.wrapped = nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )
            self._trainable = trainable

    def _steps_per_epoch(self, batch_size: int) -> int:
        return max(1, math.ceil(len(self.train_set) / self.dist.world / batch_size))

    # -- checkpoints

    @property
    def evaluated(self) -> nn.Module:
        """What validation, the checkpoints' ``model`` and so the export use: the moving
        average when there is one, else the training model."""
        return self.model if self.average is None else self.average.model

    def state(self) -> dict[str, Any]:
        return {
            **checkpoint_weights(self.model, self.average),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "epoch": self.epoch,
            "best": self.best,
            "validation": self.best_validation,
            "history": self.history,
            "config": self.config.to_dict(),
            "torch_rng": torch.get_rng_state(),
        }

    def resume(self, path: str | Path) -> None:
        path = Path(path)
        config = self.config
        state = read_resume_checkpoint(
            path, self.device, config.to_dict(), config.total_epochs, completed
        )
        try:
            restore_weights(self.model, self.average, state)
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.scaler.load_state_dict(state["scaler"])
            self.epoch = int(state["epoch"])
            self.best = float(state["best"])
            self.best_validation = state.get("validation")
            self.history = list(state["history"])
            torch.set_rng_state(state["torch_rng"].cpu())
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CheckpointError(
                f"{path}: incomplete training checkpoint ({reason[:200]})"
            ) from None

    # -- loop

    def _loader(
        self, dataset: SegmentationDataset, batch_size: int, train: bool
    ) -> torch.utils.data.DataLoader:
        generator = torch.Generator()
        generator.manual_seed(self.config.seed * 1000 + self.epoch)
        sampler: torch.utils.data.Sampler | None
        if self.dist.world > 1 and train:
            sampler = torch.utils.data.distributed.DistributedSampler(
                dataset, seed=self.config.seed, shuffle=True
            )
            sampler.set_epoch(self.epoch)
        else:
            sampler = (
                torch.utils.data.RandomSampler(dataset, generator=generator) if train else None
            )
        return torch.utils.data.DataLoader(
            dataset,
            batch_size=batch_size,
            sampler=sampler,
            num_workers=self.config.workers,
            drop_last=False,
        )

    def train_epoch(self) -> float:
        from tqdm import tqdm

        stage = self.config.stage_at(self.epoch)
        self.wrapped.train()
        set_encoder_frozen(self.model, stage.freeze_encoder)
        self._wrap()
        device_batch = stage.batch_size
        if self.config.max_device_batch:
            device_batch = min(device_batch, self.config.max_device_batch)
        accumulate = math.ceil(stage.batch_size / device_batch)
        self.train_set.set_epoch(self.epoch)
        loader = self._loader(self.train_set, device_batch, train=True)
        total, count = 0.0, 0
        self.optimizer.zero_grad(set_to_none=True)
        bar = tqdm(
            loader,
            desc=f"epoch {self.epoch + 1}/{self.config.total_epochs} ({stage.name})",
            unit="batch",
            disable=not (self.dist.main and self.progress),
            leave=False,
        )
        for step, (images, masks) in enumerate(bar):
            images, masks = images.to(self.device), masks.to(self.device)
            with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.amp):
                logits = self.wrapped(images)
                loss = segmentation_loss(logits.float(), masks, self.config.loss, self.weights)
            self.scaler.scale(loss / accumulate).backward()
            if (step + 1) % accumulate == 0 or step + 1 == len(loader):
                self.scaler.step(self.optimizer)
                self.scaler.update()
                self.optimizer.zero_grad(set_to_none=True)
                self.scheduler.step()
                if self.average is not None:
                    self.average.update(self.model)
            total += loss.item() * len(images)
            count += len(images)
            bar.set_postfix(loss=f"{loss.item():.3f}")
        return total / max(count, 1)

    @torch.no_grad()
    def confusion(self) -> NDArray[np.int64]:
        """(C, C) int64 pixel counts of the validation set, rows = truth, columns = the
        :attr:`evaluated` model's argmax."""
        model = self.evaluated.eval()
        matrix = np.zeros((self.config.num_classes, self.config.num_classes), dtype=np.int64)
        for images, masks in self._loader(
            self.val_set, max(1, self.config.stages[-1].batch_size), train=False
        ):
            logits = model(images.to(self.device))
            matrix = update_confusion(matrix, logits.cpu(), masks)
        return matrix

    def validate(self) -> SegmentationScores:
        """mIoU, pixel accuracy and per-class IoU on the validation set."""
        return scores(self.confusion())

    def fit(self, stop_after: int | None = None) -> dict[str, Any]:
        """Train until the schedule ends (or ``stop_after`` epochs in this call)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.dist.main:
            atomic_write_text(self.run_dir / "config.yaml", dump(self.config))
        done = 0
        while self.epoch < self.config.total_epochs:
            if stop_after is not None and done >= stop_after:
                break
            start = time.perf_counter()
            loss = self.train_epoch()
            row: dict[str, Any] = {
                "epoch": self.epoch + 1,
                "stage": self.config.stage_at(self.epoch).name,
                "lr": self.optimizer.param_groups[0]["lr"],
                "train_loss": round(loss, 5),
            }
            self.epoch += 1
            done += 1
            validate = (
                self.epoch % self.config.val_every == 0 or self.epoch == self.config.total_epochs
            )
            if self.dist.main:
                if validate:
                    matrix = self.confusion()
                    result = scores(matrix)
                    row.update(
                        val_miou=round(result.miou, 5),
                        val_pixel_accuracy=round(result.pixel_accuracy, 5),
                    )
                    row["val_iou"] = [None if v is None else round(v, 4) for v in result.iou]
                    row["val_confusion"] = matrix.tolist()
                    if result.miou > self.best:
                        self.best = result.miou
                        self.best_validation = {
                            "epoch": self.epoch,
                            "miou": result.miou,
                            "class_iou": list(result.iou),
                            "confusion_matrix": row["val_confusion"],
                        }
                        save_checkpoint(self.run_dir / "best.pt", self.state())
                row["seconds"] = round(time.perf_counter() - start, 2)
                self.history.append(row)
                save_checkpoint(self.run_dir / "last.pt", self.state())
                write_training_log(self.run_dir, self.history)
                self._board.write(row)
            if self.dist.world > 1:
                import torch.distributed as dist

                dist.barrier()
        return {"epochs": self.epoch, "best_miou": self.best, "history": self.history}
