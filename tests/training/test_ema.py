"""The moving average of the weights (``ema_decay``): its arithmetic by hand, and in the
trainer: off, training is today's; on, validation, checkpoints and the export are the
average's, the training model is untouched, and resume restores the average."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from mafs_tools.errors import CheckpointError
from training.config import StageConfig, TrainConfig, load_config
from training.ema import WeightAverage, effective_decay, update_average_
from training.export import load_checkpoint
from training.trainer import Trainer

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning", "ignore::DeprecationWarning")


def test_effective_decay_warms_up_as_timm() -> None:
    assert effective_decay(0.999, 0) == pytest.approx(1 / 10)
    assert effective_decay(0.999, 8) == pytest.approx(9 / 18)
    assert effective_decay(0.999, 890) == pytest.approx(891 / 900)
    assert effective_decay(0.99, 890) == pytest.approx(0.99)  # reached at (10d - 1)/(1 - d)
    assert effective_decay(0.5, 1000) == 0.5


def test_update_blends_floats_and_copies_integers() -> None:
    average = {"w": torch.tensor([1.0, 2.0]), "n": torch.tensor(3)}
    update_average_(average, {"w": torch.tensor([3.0, 6.0]), "n": torch.tensor(7)}, 0.75)
    assert torch.equal(average["w"], torch.tensor([1.5, 3.0]))  # 0.75 * a + 0.25 * w
    assert average["n"].item() == 7


def test_weight_average_follows_parameters_and_batch_norm_buffers() -> None:
    """Two updates of a Linear + BatchNorm1d by hand: decays 0.1 then 2/11 (warm-up under
    0.9); the running statistics are averaged, the batch count copied, the model kept."""
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    average = WeightAverage(model, 0.9)
    start = {k: v.clone() for k, v in model.state_dict().items()}
    expected = {k: v.clone().float() for k, v in start.items()}
    for step in range(2):
        with torch.no_grad():
            for parameter in model.parameters():
                parameter.add_(1.0 + step)
        model.train()
        model(torch.randn(4, 2))  # moves running_mean / running_var, counts a batch
        decay = (1 + step) / (10 + step)
        expected = {
            k: decay * expected[k] + (1 - decay) * v.float() for k, v in model.state_dict().items()
        }
        current = {k: v.clone() for k, v in model.state_dict().items()}
        average.update(model)
        for key, value in model.state_dict().items():
            assert torch.equal(value, current[key]), key  # the model is not touched
    state = average.model.state_dict()
    assert average.updates == 2 and not average.model.training
    for key in ("0.weight", "0.bias", "1.weight", "1.running_mean", "1.running_var"):
        assert torch.allclose(state[key], expected[key], atol=1e-6), key
        assert not torch.allclose(state[key], model.state_dict()[key]), key
    assert state["1.num_batches_tracked"].item() == 2
    assert not any(p.requires_grad for p in average.model.parameters())


@settings(max_examples=30, deadline=None)
@given(
    st.floats(0.0, 0.9999),
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=20),
)
def test_the_average_stays_within_the_weights_it_saw(decay: float, values: list[float]) -> None:
    model = nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.fill_(0.0)
    average = WeightAverage(model, decay)
    for value in values:
        with torch.no_grad():
            model.weight.fill_(value)
        average.update(model)
    seen = [0.0, *values]
    result = float(average.model.weight)
    assert min(seen) - 1e-3 <= result <= max(seen) + 1e-3


def _config(ema_decay: float) -> TrainConfig:
    stages = [StageConfig("unfrozen", 2, 8, False)]
    return TrainConfig(
        model="segformer", input_size=64, stages=stages, lr=1e-3, seed=3, ema_decay=ema_decay
    )


@pytest.fixture(scope="module")
def runs(paper_route: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trainer]:
    """Two epochs without an average (``plain``) and with one (``straight``), and the latter
    again interrupted after one epoch and resumed from its ``last.pt`` (``resumed``)."""
    root = tmp_path_factory.mktemp("ema")
    plain = Trainer(_config(0.0), paper_route, root / "plain", device="cpu", progress=False)
    plain.fit()
    straight = Trainer(_config(0.9), paper_route, root / "straight", device="cpu", progress=False)
    straight.fit()
    first = Trainer(_config(0.9), paper_route, root / "resumed", device="cpu", progress=False)
    first.fit(stop_after=1)
    resumed = Trainer(_config(0.9), paper_route, root / "resumed", device="cpu", progress=False)
    resumed.resume(root / "resumed" / "last.pt")
    assert resumed.epoch == 1
    resumed.fit()
    return {"plain": plain, "straight": straight, "resumed": resumed}


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _timeless(history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k != "seconds"} for row in history]


def test_decay_0_trains_as_without_an_average(runs: dict[str, Trainer]) -> None:
    """``ema_decay: 0`` keeps no average and writes today's checkpoint; with an average the
    training model's weights and losses are bit-identical: the average never feeds back."""
    plain, straight = runs["plain"], runs["straight"]
    assert plain.average is None and plain.evaluated is plain.model
    assert _equal(plain.model.state_dict(), straight.model.state_dict())
    assert [r["train_loss"] for r in plain.history] == [r["train_loss"] for r in straight.history]
    state = torch.load(plain.run_dir / "last.pt", weights_only=True)
    assert not {"training_model", "ema_updates"} & set(state)
    assert _equal(state["model"], plain.model.state_dict())


def test_validation_checkpoints_and_export_use_the_average(runs: dict[str, Trainer]) -> None:
    trainer = runs["straight"]
    assert trainer.average is not None and trainer.evaluated is trainer.average.model
    average = trainer.average.model.state_dict()
    steps = trainer.scheduler.last_epoch
    assert trainer.average.updates == steps > 0
    assert not _equal(average, trainer.model.state_dict())
    last = torch.load(trainer.run_dir / "last.pt", weights_only=True)
    assert _equal(last["model"], average) and last["ema_updates"] == steps
    assert _equal(last["training_model"], trainer.model.state_dict())
    assert trainer.history[-1]["val_miou"] == round(trainer.validate().miou, 5)
    best = torch.load(trainer.run_dir / "best.pt", weights_only=True)
    assert best["best"] == pytest.approx(max(r["val_miou"] for r in trainer.history), abs=1e-5)
    assert not _equal(best["model"], best["training_model"])
    exported, _, _ = load_checkpoint(trainer.run_dir / "last.pt")  # what `mafs export` reads
    assert _equal(exported.state_dict(), average)


def test_resume_restores_the_average(runs: dict[str, Trainer]) -> None:
    """One epoch, then resume from ``last.pt`` for the second: the training model, the
    average, its count and every validation equal the uninterrupted run's."""
    straight, resumed = runs["straight"], runs["resumed"]
    assert straight.average is not None and resumed.average is not None
    assert resumed.average.updates == straight.average.updates
    assert _equal(resumed.model.state_dict(), straight.model.state_dict())
    assert _equal(resumed.average.model.state_dict(), straight.average.model.state_dict())
    assert _timeless(resumed.history) == _timeless(straight.history)


def test_a_checkpoint_without_its_average_is_incomplete(
    runs: dict[str, Trainer], paper_route: Path, tmp_path: Path
) -> None:
    state = torch.load(runs["straight"].run_dir / "last.pt", weights_only=True)
    del state["training_model"]
    torch.save(state, tmp_path / "last.pt")
    trainer = Trainer(_config(0.9), paper_route, tmp_path / "run", device="cpu", progress=False)
    with pytest.raises(CheckpointError, match=r"last\.pt: incomplete training checkpoint"):
        trainer.resume(tmp_path / "last.pt")


def test_the_recipes_leave_the_average_off() -> None:
    """Off in the recipes until measured; on from the YAML path's ``--set``."""
    for recipe in ("cpu", "paper"):
        assert load_config(None, model="segformer", recipe=recipe).ema_decay == 0.0
    assert load_config(None, ["ema_decay=0.99"], "segformer", "cpu").ema_decay == 0.99
