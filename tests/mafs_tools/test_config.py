"""The one ``--set`` grammar: dotted keys, YAML values, typed, with sources."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from localization.config import FilterConfig
from localization.types import RunConfig
from mafs_tools.cli.main import main
from mafs_tools.config import Setting, build, flatten, parse_set, read_yaml
from mafs_tools.errors import ConfigError
from mafs_tools.simulate.trajectory import FlightPlan
from training.config import TrainConfig, configure


def test_dotted_keys_and_yaml_values_reach_nested_fields() -> None:
    settings = parse_set(
        [
            "filter.particles=200",
            "filter.altitude.range_m=[120, 300]",
            "filter.motion.position_m=2.5",
            "filter.likelihood.scale=1e-3",
            "filter.recovery.enabled=false",
            "filter.search.recheck.frames=4",
            "localize.prior=null",
            "localize.max_frames=7",
        ]
    )
    configured = build(RunConfig, settings)
    f = configured.value.filter
    assert f.particles == 200
    assert f.altitude.range_m == (120.0, 300.0)
    assert f.motion.position_m == 2.5
    assert f.likelihood.scale == 0.001
    assert f.recovery.enabled is False
    assert f.search.recheck.frames == 4
    assert configured.value.localize.max_frames == 7
    assert configured.sources["filter.motion.position_m"] == "--set"
    assert configured.sources["filter.motion.yaw_deg"] == "default"


def test_every_filter_field_is_a_key() -> None:
    from dataclasses import fields, is_dataclass

    def leaves(cls: type, prefix: str) -> set[str]:
        found: set[str] = set()
        for f in fields(cls):
            value = getattr(cls(), f.name)
            if is_dataclass(value):
                found |= leaves(type(value), f"{prefix}{f.name}.")
            else:
                found.add(f"{prefix}{f.name}")
        return found

    keys = set(build(RunConfig, []).sources)
    assert leaves(FilterConfig, "filter.") == {k for k in keys if k.startswith("filter.")}
    assert {"filter.motion.position_m", "filter.search.explore.share"} <= keys


def test_later_layers_win_and_sources_follow(tmp_path: Path) -> None:
    path = tmp_path / "mine.yaml"
    path.write_text("filter:\n  particles: 300\n  init:\n    layers: 2\n")
    settings = [*read_yaml(path), *parse_set(["filter.particles=400"])]
    configured = build(RunConfig, settings)
    assert configured.value.filter.particles == 400
    assert configured.value.filter.init.layers == 2
    assert configured.sources["filter.particles"] == "--set"
    assert configured.sources["filter.init.layers"] == "mine.yaml"


def test_unknown_key_names_its_source_and_lists_valid_keys(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as raised:
        build(FilterConfig, parse_set(["partcles=10"]))
    message = str(raised.value)
    assert message.startswith("--set: unknown setting 'partcles'; valid keys: particles, ")
    assert "motion.position_m" in message and "\n" not in message
    path = tmp_path / "typo.yaml"
    path.write_text("filter:\n  partcles: 10\n")
    with pytest.raises(ConfigError, match=r"^typo.yaml: unknown setting 'filter.partcles'"):
        build(RunConfig, read_yaml(path))


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("particles=abc", "--set: particles: expected an integer, got 'abc'"),
        ("recovery.enabled=3", "--set: recovery.enabled: expected true or false, got 3"),
        (
            "altitude.range_m=[1, 2, 3]",
            "--set: altitude.range_m: expected a list of 2 values",
        ),
        ("altitude.range_m=[300, 100]", "--set: altitude.range_m must satisfy 0 < low <= high"),
        (
            "resampling.scheme=nope",
            "--set: resampling.scheme: expected one of systematic, stratified",
        ),
        ("recovery=3", "--set: unknown setting 'recovery'"),
        ("particles", "--set 'particles': expected KEY=VALUE"),
        ("particles=[1", "--set 'particles=[1': the value is not valid YAML"),
        ("particles=5", "--set: the filter needs at least 10 particles"),
        ("adaptive.min_particles=5", "--set: the filter needs at least 10 particles"),
        ("likelihood.scale=0", "--set: likelihood.scale must be positive, got 0"),
        ("search.candidates=-1", "--set: search.candidates must be 0 or more, got -1"),
        (
            "search.recheck.history=0",
            "--set: search.recheck.keep and search.recheck.history must be at least 1",
        ),
        ("search.explore.weight=0", "--set: search.explore.weight must be in (0, 1], got 0"),
        ("search.recheck.ratio=0", "--set: search.recheck.ratio must be positive, got 0"),
    ],
)
def test_bad_values_give_one_line(item: str, message: str) -> None:
    with pytest.raises(ConfigError) as raised:
        build(FilterConfig, parse_set([item]))
    assert str(raised.value).startswith(message)


def test_lists_of_dataclasses_index_and_grow() -> None:
    data = {"stages": [{"name": "a", "epochs": 1}, {"name": "b", "epochs": 2}]}
    configured = build(TrainConfig, [*flatten(data, "x.yaml"), *parse_set(["stages.1.epochs=9"])])
    assert [s.epochs for s in configured.value.stages] == [1, 9]
    assert configured.sources["stages.1.epochs"] == "--set"
    assert configured.sources["stages.0.epochs"] == "x.yaml"
    with pytest.raises(ConfigError, match=r"^--set: stages.4.epochs: stages has 1 entries"):
        build(TrainConfig, parse_set(["stages.4.epochs=1"]))


def test_show_lists_every_key_as_yaml_with_its_source() -> None:
    configured = build(RunConfig, [Setting("filter.particles", 123, "--particles")])
    text = configured.show()
    lines = text.splitlines()
    assert len(lines) == len(configured.sources)
    assert "filter.particles:" in lines[0] and lines[0].endswith("# --particles")
    parsed = yaml.safe_load(text)
    assert parsed["filter.particles"] == 123
    assert parsed["filter.altitude.range_m"] == [100.0, 500.0]
    assert parsed["localize.prior"] is None


def test_train_typo_blames_set_not_the_yaml_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert configure(None, ["stages.0.epochs=2"], model="segformer").value.stages[0].epochs == 2
    code = main(["train", "segformer", "--data", ".", "--out", "/nonexistent/x", "--set", "lr_x=1"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("mafs: error: --set: unknown setting 'lr_x'; valid keys: model,")
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", "MAP", "--out", "OUT"],
        ["localize", "ROUTE", "--out", "OUT", "--masks"],
        ["bench", "smoke"],
    ],
)
def test_every_command_names_set_as_the_source_of_a_bad_key(
    command: list[str], make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_route()
    args = [
        {"MAP": str(root / "map"), "ROUTE": str(root), "OUT": str(tmp_path / "o")}.get(a, a)
        for a in command
    ]
    assert main([*args, "--set", "bogus.key=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mafs: error: --set: unknown setting 'bogus.key'; valid keys: ")
    assert err.count("\n") == 1


def test_show_config_on_localize_names_options_files_and_set(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_route()
    config = tmp_path / "run.yaml"
    config.write_text("filter:\n  init:\n    layers: 3\n  particles: 700\n")
    args = ["localize", str(root), "--out", str(tmp_path / "o"), "--masks", "--show-config"]
    extra = ["--config", str(config), "--particles", "900", "--set", "localize.samples=64"]
    assert main([*args, *extra]) == 0
    shown = {
        line.split(":")[0]: line.rsplit("# ", 1)[1] for line in capsys.readouterr().out.splitlines()
    }
    assert shown["filter.init.layers"] == "run.yaml"
    assert shown["filter.particles"] == "--particles"
    assert shown["localize.samples"] == "--set"
    assert shown["filter.roughening.constant"] == "default"
    assert not (tmp_path / "o").exists()


def test_show_config_on_simulate_and_bench(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_route()
    args = ["simulate", str(root / "map"), "--out", str(tmp_path / "o"), "--preset", "hard"]
    assert main([*args, "--set", "yaw_bias_deg=9", "--show-config"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert "disagreement.yaw_bias_deg:         9.0           # --set" in lines
    assert "disagreement.confusion_share:      0.2           # presets/hard.yaml" in lines
    assert "plan.length_m:                     4000.0        # default" in lines
    assert main(["bench", "smoke", "--seeds", "1", "--show-config"]) == 0
    out = yaml.safe_load(capsys.readouterr().out)
    assert out["seeds"] == 1 and out["filter.particles"] == 1500
    assert out["methods"] == ["swa", "ncc"]


def test_one_order_defaults_file_options_set(tmp_path: Path) -> None:
    """Every command's layers: defaults < file < options < --set, whatever order they are
    handed in (``build`` takes them by name)."""
    path = tmp_path / "run.yaml"
    path.write_text("filter:\n  particles: 300\n  init:\n    layers: 2\n")
    options = [
        Setting("filter.particles", 400, "--particles"),
        Setting("localize.seed", 4, "--seed"),
    ]
    configured = build(RunConfig, read_yaml(path), options, ["localize.seed=9"])
    run = configured.value
    assert (run.filter.particles, run.filter.init.layers, run.localize.seed) == (400, 2, 9)
    assert configured.sources["filter.particles"] == "--particles"
    assert configured.sources["filter.init.layers"] == "run.yaml"
    assert configured.sources["localize.seed"] == "--set"
    # mafs train used to apply --pretrained after --set: now --set wins there too.
    train = configure(
        None, ["pretrained=b.pt"], model="unet", options=[Setting("pretrained", "a.pt", "--p")]
    )
    assert train.value.pretrained == "b.pt" and train.value.model == "unet"
    assert train.sources["pretrained"] == "--set" and train.sources["model"] == "MODEL argument"


def _setting_options() -> list[tuple[str, object]]:
    import click

    from mafs_tools.cli.main import cli
    from mafs_tools.cli.settings import SettingOption

    found = []
    stack: list[tuple[str, click.Command]] = [("mafs", cli)]
    while stack:
        name, command = stack.pop()
        if isinstance(command, click.Group):
            ctx = click.Context(command)
            stack += [
                (f"{name} {sub}", command.get_command(ctx, sub))
                for sub in command.list_commands(ctx)
            ]  # type: ignore[misc]
        found += [(name, p) for p in command.params if isinstance(p, SettingOption)]
    return found


def test_setting_options_have_no_default_of_their_own() -> None:
    """A click option that stands for a setting defaults to None (left out, the layer below
    stands), its key is a key of its configuration, and its help shows that class's default."""
    import click

    from mafs_tools.config import format_value, valid_keys

    options = _setting_options()
    names = {f"{command} {max(p.opts, key=len)}" for command, p in options}  # type: ignore[attr-defined]
    assert {
        "mafs localize --particles",
        "mafs localize --device",
        "mafs bench smoke --seeds",
        "mafs extract --every-s",
        "mafs extract --format",
        "mafs simulate --seed",
        "mafs simulate --path",
        "mafs simulate --length",
        "mafs simulate --speed",
        "mafs simulate --rate",
        "mafs simulate --altitude",
        "mafs simulate --yaw",
        "mafs simulate --margin",
        "mafs simulate --camera",
        "mafs simulate --frame-width",
        "mafs simulate --format",
        "mafs simulate --kidnap-frame",
        "mafs simulate --kidnap-distance",
    } <= names
    for command, option in options:
        assert option.default is None, f"{command} {option.opts}"  # type: ignore[attr-defined]
        if option.root is None:  # type: ignore[attr-defined]
            continue
        assert option.key in valid_keys(option.root_class()), option.key  # type: ignore[attr-defined]
        help_text = option.get_help_record(click.Context(click.Command("x")))[1]  # type: ignore[attr-defined]
        default = option.dataclass_default()  # type: ignore[attr-defined]
        if not option.is_flag and default is not None and option.shows_default:  # type: ignore[attr-defined]
            shown = format_value(default)
            assert help_text.endswith(f"[default: {shown}]"), (option.opts, help_text)  # type: ignore[attr-defined]
    by_flag = {max(p.opts, key=len): p for c, p in options if c == "mafs localize"}  # type: ignore[attr-defined]
    assert by_flag["--particles"].dataclass_default() == FilterConfig().particles  # type: ignore[attr-defined]
    assert by_flag["--device"].dataclass_default() == "auto"  # type: ignore[attr-defined]
    simulate = {max(p.opts, key=len): p for c, p in options if c == "mafs simulate"}  # type: ignore[attr-defined]
    plan = FlightPlan()
    expected = {
        "--seed": 0,
        "--path": plan.kind,
        "--length": plan.length_m,
        "--speed": plan.speed_mps,
        "--rate": plan.rate_hz,
        "--altitude": plan.altitude_m,
        "--yaw": plan.yaw_mode,
        "--margin": plan.margin_m,
        "--camera": "mavic3e-wide",
        "--frame-width": 480,
        "--format": "jpg",
        "--kidnap-frame": None,
        "--kidnap-distance": plan.kidnap_m,
    }
    assert {flag: option.dataclass_default() for flag, option in simulate.items()} == expected  # type: ignore[attr-defined]


def test_show_config_prints_the_resolved_device_and_scale(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """What --show-config prints is what runs: ``auto`` as the device found here, an unset
    likelihood scale as the method's."""
    import torch

    from localization.names import LIKELIHOOD_SCALE

    root = make_route()
    args = ["localize", str(root), "--out", str(tmp_path / "o"), "--show-config"]
    assert main([*args, "--method", "ncc"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    here = "cuda" if torch.cuda.is_available() else "cpu"
    assert shown["localize.device"] == here
    assert shown["filter.likelihood.scale"] == LIKELIHOOD_SCALE["ncc"] != LIKELIHOOD_SCALE["swa"]
    assert main([*args, "--masks", "--device", "cpu", "--likelihood-scale", "0.5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(
        line.startswith("localize.device:") and line.endswith("# --device") for line in lines
    )
    assert yaml.safe_load("\n".join(lines))["filter.likelihood.scale"] == 0.5
    assert main([*args, "--masks", "--particles", "500"]) == 0
    lines = capsys.readouterr().out.splitlines()
    device = next(line for line in lines if line.startswith("localize.device:"))
    assert device.endswith(f"# default, resolved: auto -> {here}")
    floor = next(line for line in lines if line.startswith("filter.adaptive.min_particles:"))
    assert yaml.safe_load(floor)["filter.adaptive.min_particles"] == 500
    assert floor.endswith("# default, resolved: capped at filter.particles")


def test_extract_settings_take_set_and_show_what_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    video = tmp_path / "clip.MP4"
    video.write_bytes(b"never decoded: --show-config stops first")
    base = ["extract", str(video), "--out", str(tmp_path / "o"), "--show-config"]
    assert main([*base, "--every-m", "5", "--set", "quality=80", "--no-exif"]) == 0
    lines = capsys.readouterr().out.splitlines()
    shown = yaml.safe_load("\n".join(lines))
    assert (shown["every_s"], shown["every_m"], shown["quality"], shown["exif"]) == (
        None,
        5.0,
        80,
        False,
    )
    assert any(line.startswith("blur_threshold:") and line.endswith("# default") for line in lines)
    assert main([*base]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["every_s"] == 1.0
    assert main([*base, "--set", "bogus=1"]) == 2
    assert capsys.readouterr().err.startswith("mafs: error: --set: unknown setting 'bogus'")
    assert not (tmp_path / "o").exists()


def test_a_bare_particle_filter_needs_its_likelihood_scale() -> None:
    import torch

    from localization.filter import ParticleFilter
    from localization.maps import SemanticMap

    smap = SemanticMap.imagery_only(_tiny_georef(), 1.0, "cpu")
    with pytest.raises(ConfigError, match=r"filter\.likelihood\.scale is unset"):
        ParticleFilter(FilterConfig(), smap)
    scaled = ParticleFilter(FilterConfig().with_likelihood_scale("ncc"), smap)
    assert scaled.likelihood_params.scale == FilterConfig().likelihood.scale_for("ncc")
    assert isinstance(scaled.generator, torch.Generator)


def _tiny_georef():  # type: ignore[no-untyped-def]
    from mafs_tools.geo import MapGeoref, Tile

    return MapGeoref.from_tiles(Tile(296_440, 148_150, 19), Tile(296_440, 148_150, 19))


# ----------------------------------------------------------------------------- numbers

NON_FINITE_OR_OUT_OF_RANGE = [
    # (a --set item, what the one-line error must say): every float setting is finite,
    # and a declared Range (mafs_tools.config.Range) is enforced by key
    ("filter.motion.position_m=.nan", "--set: filter.motion.position_m: expected a finite"),
    ("filter.motion.position_m=.inf", "--set: filter.motion.position_m: expected a finite"),
    ("filter.motion.position_m=-.inf", "--set: filter.motion.position_m: expected a finite"),
    ("filter.motion.position_m=-5", "--set: filter.motion.position_m must be in [0, 1000] m"),
    ("filter.motion.yaw_deg=400", "--set: filter.motion.yaw_deg must be in [0, 180] deg"),
    ("filter.motion.altitude_m=-1", "--set: filter.motion.altitude_m must be in [0, 1000]"),
    ("filter.motion.relative=nan", "--set: filter.motion.relative: expected a finite"),
    (
        "filter.roughening.constant=.nan",
        "--set: filter.roughening.constant: expected a finite number",
    ),
    (
        "filter.likelihood.ess_share=.inf",
        "--set: filter.likelihood.ess_share: expected a finite number",
    ),
    ("filter.altitude.range_m=[100, .inf]", "--set: filter.altitude.range_m: expected a finite"),
    ("filter.likelihood.scale=.nan", "--set: filter.likelihood.scale: expected"),
    ("localize.clip_m=0", "--set: localize.clip_m must be in (0, 10000] m, got 0.0"),
    ("localize.map_resolution_m=0.001", "--set: localize.map_resolution_m must be in [0.05"),
    ("localize.centre_weight=-1", "--set: localize.centre_weight must be >= 0, got -1.0"),
    ("localize.prior={lat: 60, lon: .nan, alt_m: 100, yaw_deg: 0}", "--set: localize.prior"),
    # --set reaches the settings the options bound (a 1e300 m altitude crashed the kernel)
    ("filter.altitude.range_m=[1e300, 1e301]", "--set: filter.altitude.range_m must be in (0,"),
    ("filter.altitude.range_m=[0, 100]", "--set: filter.altitude.range_m must be in (0, 10000]"),
    ("localize.samples=0", "--set: localize.samples must be in [16, 65536], got 0"),
    ("localize.search_samples=-1", "--set: localize.search_samples must be in [0, 65536]"),
    ("localize.seed=-1", "--set: localize.seed must be in [0, "),
    ("localize.seed=99999999999999999999999", "--set: localize.seed must be in [0, "),
    ("localize.max_frames=0", "--set: localize.max_frames must be >= 1, got 0"),
    ("localize.max_frames=-1", "--set: localize.max_frames must be >= 1, got -1"),
]


@pytest.mark.parametrize(("item", "message"), NON_FINITE_OR_OUT_OF_RANGE)
def test_a_non_finite_or_unphysical_number_is_refused_by_key(item: str, message: str) -> None:
    with pytest.raises(ConfigError) as raised:
        build(RunConfig, parse_set([item]))
    assert str(raised.value).startswith(message), str(raised.value)
    assert "\n" not in str(raised.value)


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("filter:\n  motion:\n    position_m: .nan\n", "run.yaml: filter.motion.position_m"),
        ("filter:\n  motion:\n    yaw_deg: -3\n", "run.yaml: filter.motion.yaw_deg must be"),
        ("localize:\n  clip_m: .inf\n", "run.yaml: localize.clip_m: expected a finite"),
    ],
)
def test_a_file_setting_is_refused_naming_the_file(
    tmp_path: Path, yaml_text: str, message: str
) -> None:
    path = tmp_path / "run.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError) as raised:
        build(RunConfig, read_yaml(path))
    assert str(raised.value).startswith(message), str(raised.value)


def test_motion_noise_built_in_code_is_checked_too() -> None:
    from localization.config import MotionNoise

    with pytest.raises(ConfigError, match=r"^MotionNoise.position_m must be in \[0, 1000\] m"):
        MotionNoise(position_m=-5.0)
    with pytest.raises(ConfigError, match=r"^MotionNoise.yaw_deg must be a finite number"):
        MotionNoise(yaw_deg=float("nan"))


# ----------------------------------------------------------------------------- YAML aliases


def _laughs(levels: int, fan: int = 10) -> str:
    """The 'billion laughs': ``levels`` anchors, each a list of ``fan`` aliases of the last."""
    lines = ["    - &x0 [" + ",".join(["1"] * fan) + "]"]
    for i in range(1, levels):
        lines.append(f"    - &x{i} [" + ",".join([f"*x{i - 1}"] * fan) + "]")
    return "filter:\n  init:\n    layers:\n" + "\n".join(lines) + "\n"


ALIAS_BOMBS = {
    "nine levels (10^9 values, 600 bytes)": (_laughs(9), "expands to over 100,000 values"),
    "five levels (10^5)": (_laughs(6), "expands to over 100,000 values"),
    "wide fan-out": (
        "a: &a [" + ",".join(["1"] * 400) + "]\nb: [" + ",".join(["*a"] * 400) + "]\n",
        "expands to over 100,000 values",
    ),
    "mapping merge keys": (
        "a: &a {"
        + ",".join(f"k{i}: {i}" for i in range(500))
        + "}\n"
        + "".join(f"b{j}: {{<<: *a}}\n" for j in range(300)),
        "expands to over 100,000 values",
    ),
    "an alias inside its own anchor": ("filter: &a\n  layers: [*a]\n", "refers to its own anchor"),
}


@pytest.mark.parametrize(("text", "message"), ALIAS_BOMBS.values(), ids=ALIAS_BOMBS.keys())
def test_a_yaml_alias_bomb_is_refused_in_bounded_time(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as raised:
        read_yaml(path)
    assert str(raised.value).startswith(f"{path}: ") and message in str(raised.value)
    from mafs_tools.config import load_yaml

    with pytest.raises(ConfigError, match=f"^--set: .*{message}"):
        load_yaml(text, "--set")


def test_aliases_within_the_bound_still_work(tmp_path: Path) -> None:
    path = tmp_path / "ok.yaml"
    path.write_text("base: &b {particles: 300, init: {layers: 2}}\nfilter:\n  <<: *b\n")
    settings = [s for s in read_yaml(path) if s.key.startswith("filter.")]
    assert build(RunConfig, settings).value.filter.particles == 300


@pytest.mark.parametrize(
    "command",
    [
        ["localize", "ROUTE", "--out", "OUT", "--masks", "--config", "BOMB"],
        ["train", "segformer", "--data", "ROUTE", "--out", "OUT", "--config", "BOMB"],
        ["bench", "BOMB", "--work", "OUT"],
    ],
    ids=["localize --config", "train --config", "bench suite file"],
)
def test_every_command_refuses_an_alias_bomb_in_one_line(
    command: list[str], make_route, tmp_path: Path, refused
) -> None:
    root = make_route()
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(_laughs(9))
    names = {"ROUTE": str(root), "OUT": str(tmp_path / "o"), "BOMB": str(bomb)}
    refused([names.get(a, a) for a in command], [root, bomb], "bomb.yaml", "aliases")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["localize", "ROUTE", "--out", "OUT", "--masks", "--config", "BIG"],
        ["train", "segformer", "--data", "ROUTE", "--out", "OUT", "--config", "BIG"],
        ["bench", "BIG", "--work", "OUT"],
    ],
    ids=["localize --config", "train --config", "bench suite file"],
)
def test_every_command_refuses_a_settings_file_over_a_mebibyte(
    command: list[str], make_route, tmp_path: Path, refused
) -> None:
    """A settings file is read up to 1 MiB (a 50 MB one kept the YAML parser busy for
    minutes before any check)."""
    root = make_route()
    big = tmp_path / "big.yaml"
    big.write_text("description: " + "x" * (1 << 20) + "\n")
    names = {"ROUTE": str(root), "OUT": str(tmp_path / "o"), "BIG": str(big)}
    refused([names.get(a, a) for a in command], [root, big], "big.yaml", "larger than 1 MiB")
    assert not (tmp_path / "o").exists()


def test_a_set_value_alias_bomb_is_refused(refused, make_route, tmp_path: Path) -> None:
    root = make_route()
    value = (
        "[&a [1,1,1,1,1,1,1,1,1,1], &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a], "
        + ", ".join(
            f"&{c} [" + ",".join([f"*{p}"] * 10) + "]"
            for p, c in zip("bcdefgh", "cdefghi", strict=True)
        )
        + "]"
    )
    args = ["localize", root, "--out", tmp_path / "o", "--masks", "--set", f"filter.layers={value}"]
    refused(args, [root], "--set", "aliases")


def test_a_resolved_setting_keeps_the_optional_nested_values() -> None:
    """Resolving one key (the device) keeps a nested ``X | None`` value (the prior pose)
    as its dataclass, and the other keys' values and sources."""
    from mafs_tools.geo import Pose

    prior = Pose(lat=60.1, lon=24.9, alt_m=200.0, yaw_deg=30.0)
    configured = build(RunConfig, options=[Setting("localize.prior", prior, "--prior")])
    resolved = configured.resolved("localize.device", "cpu", "auto -> cpu")
    assert resolved.value.localize.prior == prior
    assert resolved.value.localize.device == "cpu"
    assert resolved.sources["localize.prior"] == "--prior"
    assert resolved.sources["localize.device"] == "default, resolved: auto -> cpu"
