"""``mafs localize --model``: the model is opened and probed before any work starts.

A model that does not fit (its card, its input, its outputs) is refused in one line naming
the model (not a frame's label file), exit 2, before the output folder, its lock or
anything else is made, and every input byte-identical.
"""

from __future__ import annotations

from pathlib import Path

import pytest

NAN = float("nan")
CASES: dict[str, tuple[str, dict[str, object], list[str]]] = {
    # name: (model variant, card beyond input_size [32, 32], what the line must name)
    "input of one channel": ("onechan", {}, ["onechan.onnx", "1-channel"]),
    "rank-2 output": ("rank2", {}, ["rank2.onnx", "(N, C, H, W)"]),
    "NaN logits": ("nan", {}, ["nan.onnx", "non-finite logits"]),
    "labels output 200": ("labels200", {}, ["labels200.onnx", "[200]"]),
    "fails at run time": ("badreshape", {}, ["badreshape.onnx", "fails on a (1, 3, 32, 32)"]),
    "card mean NaN": ("good", {"mean": [NAN, NAN, NAN]}, ["good.onnx.json", "mean"]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_model_is_refused_before_any_work(
    name: str, tmp_path: Path, make_route, onnx_model, refused
) -> None:
    variant, card, named = CASES[name]
    model = onnx_model(variant, card={"input_size": [32, 32], **card})
    routes = [make_route("a", frames=3), make_route("b", frames=3)]
    out = tmp_path / "runs" / "out"
    args = ["localize", *routes, "--model", model, "--particles", "200", "--out", out, "--quiet"]
    line = refused(args, [model.parent, *routes], *named)
    assert line.startswith(f"mafs: error: {model}"), line
    assert not (tmp_path / "runs").exists()


def test_a_model_that_fits_localises(tmp_path: Path, make_route, onnx_model) -> None:
    from mafs_tools.cli.main import main

    route, model = make_route("a", frames=3), onnx_model("good")
    out = tmp_path / "out"
    args = ["localize", route, "--model", model, "--particles", "200", "--out", out, "--quiet"]
    assert main([str(a) for a in args]) == 0
    assert (out / "metrics.json").is_file() and len(list((out / "masks").iterdir())) > 0


def test_soft_masks_run_on_the_models_probabilities(tmp_path: Path, make_route, onnx_model) -> None:
    """``--set localize.soft_masks=true``: the run reads the model's class probabilities
    (its kept masks are still the argmax, the same as a hard run's) and says so in the
    settings it ran."""
    from mafs_tools.cli.main import main

    route, model = make_route("a", frames=3), onnx_model("good")
    outs = {}
    for soft in (False, True):
        out = tmp_path / f"out-{soft}"
        args = ["localize", route, "--model", model, "--particles", "200", "--out", out,
                "--quiet", "--set", f"localize.soft_masks={str(soft).lower()}"]  # fmt: skip
        assert main([str(a) for a in args]) == 0
        outs[soft] = out
    for name in ("masks",):
        hard_masks = sorted(p.name for p in (outs[False] / name).iterdir())
        assert hard_masks == sorted(p.name for p in (outs[True] / name).iterdir())
        for mask in hard_masks:
            assert (outs[False] / name / mask).read_bytes() == (
                outs[True] / name / mask
            ).read_bytes()
    trajectories = [(outs[s] / "trajectory.csv").read_text() for s in (False, True)]
    assert trajectories[0] != trajectories[1]  # the probabilities did reach the filter
    ran = (outs[True] / "localize.yaml").read_text().splitlines()
    assert [line.split()[:2] for line in ran if line.startswith("localize.soft_masks:")] == [
        ["localize.soft_masks:", "true"]
    ]
