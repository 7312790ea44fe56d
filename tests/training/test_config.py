"""Run configs: composed from parts, their flags (one syntax, a help line each), and the start-up validation of
every value (before any data is built)."""
from __future__ import annotations

import dataclasses
import json

import pytest

from drwkv.lifelong import LifelongConfig
from drwkv.train import main as train_main
from drwkv.training.config import TrainConfig, config_from_args


def _bool_fields(config_cls) -> list[str]:
    return [f.name for f in dataclasses.fields(config_cls) if f.type in (bool, "bool")]


@pytest.mark.parametrize("config_cls", [TrainConfig, LifelongConfig])
def test_every_boolean_field_has_a_yes_and_a_no_flag(config_cls, capsys):
    names = _bool_fields(config_cls)
    assert {"progress"} <= set(names)
    for name in names:
        flag = name.replace("_", "-")
        assert getattr(config_from_args([f"--no-{flag}"], config_cls=config_cls, presets={"p": {}}), name) is False
        if (config_cls, name) == (LifelongConfig, "state_carry"):  # parsed, then refused: single-task only
            with pytest.raises(ValueError, match="state_carry is for single-task training"):
                config_from_args([f"--{flag}"], config_cls=config_cls, presets={"p": {}})
        else:
            assert getattr(config_from_args([f"--{flag}"], config_cls=config_cls, presets={"p": {}}), name) is True
        with pytest.raises(SystemExit):  # a boolean takes no value (so `--x false` cannot read as true)
            config_from_args([f"--{flag}", "false"], config_cls=config_cls, presets={"p": {}})
    assert "unrecognized arguments: false" in capsys.readouterr().err


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(target_returns=(float("nan"),)), "target_returns entry must be a finite number, got nan"),
        (dict(target_returns=(float("inf"),)), "target_returns entry must be a finite number, got inf"),
        (dict(learning_rate=float("nan")), "learning_rate must be a finite number"),
        (dict(learning_rate=0.0), "learning_rate, reward_scale and grad_clip must be > 0"),
        (dict(grad_clip=-1.0), "learning_rate, reward_scale and grad_clip must be > 0"),
        (dict(dropout=1.0), r"dropout must be in \[0, 1\)"),
        (dict(betas=(0.9, 1.0)), r"betas must be two numbers in \[0, 1\)"),
        (dict(betas=(0.9,)), r"betas must be two numbers"),
        (dict(weight_decay=-0.1), "weight_decay must be >= 0"),
        (dict(embed_dim=60), r"embed_dim \(60\) must be divisible by head_size \(32\)"),
        (dict(kind="dt", embed_dim=64, n_heads=3), r"divisible by n_heads \(3\)"),
        (dict(n_heads=0), "n_heads must be >= 1"),
        (dict(eval_at=(5, 2000)), r"eval_at steps must be in \[1, updates=1000\], got \[2000\]"),
        (dict(eval_every=-1), "eval_every must be >= 0"),
        (dict(seed=-1), "seed must be >= 0"),
        (dict(updates=1.5), "updates must be an int, got 1.5"),
        (dict(progress="false"), "progress must be a bool, got 'false'"),
        (dict(dataset=""), "dataset must name a dataset"),
        (dict(dclaw_eval_noise=0.9), r"dclaw_eval_noise must be in \[0, 0.5\]"),
    ],
)
def test_train_config_rejects_bad_values(settings, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**settings)


def test_config_file_values_are_checked_too(tmp_path):
    file = tmp_path / "c.json"
    file.write_text(json.dumps({"tensorboard": "no", "updates": 10}))
    with pytest.raises(ValueError, match="tensorboard must be a bool, got 'no'"):
        config_from_args(["--config", str(file)])


def test_nan_target_fails_at_start_up_and_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    # The dataset does not even exist: the config is refused before anything is opened or built.
    assert train_main(["--dataset", str(tmp_path / "missing.hdf5"), "--out", str(out),
                       "--target-returns", "nan", "--no-progress"]) == 2
    assert "target_returns entry must be a finite number, got nan" in capsys.readouterr().err
    assert not out.exists()


# --- configs from parts ------------------------------------------------------------------------------
def _annotated_in(klass) -> set[str]:
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
    body = next(node for node in tree.body if isinstance(node, ast.ClassDef)).body
    return {node.target.id for node in body if isinstance(node, ast.AnnAssign)}


@pytest.mark.parametrize("config_cls", [TrainConfig, LifelongConfig])
def test_every_field_is_declared_once_in_a_part_or_the_command(config_cls):
    classes = [k for k in config_cls.__mro__ if dataclasses.is_dataclass(k)]
    for f in dataclasses.fields(config_cls):
        declared = [k.__name__ for k in classes if f.name in _annotated_in(k)]
        assert len(declared) == 1, (f.name, declared)


def test_the_commands_share_the_parts_and_add_only_their_own_fields():
    from drwkv.models.config import ArchitectureConfig, ModelConfig
    from drwkv.training.config import DataConfig, EvalConfig, OptimConfig, RunConfig, SharedConfig

    names = lambda cls: {f.name for f in dataclasses.fields(cls)}  # noqa: E731
    parts = [DataConfig, ArchitectureConfig, OptimConfig, EvalConfig, RunConfig]
    assert names(SharedConfig) == set().union(*map(names, parts))
    assert names(TrainConfig) & names(LifelongConfig) == names(SharedConfig)
    assert names(ArchitectureConfig) < names(ModelConfig)  # the model's config builds on the same part
    # Saved configs stay flat: one JSON value per field, no nested parts.
    for config in (TrainConfig(), LifelongConfig()):
        saved = dataclasses.asdict(config)
        assert list(saved) == [f.name for f in dataclasses.fields(config)]
        assert not any(isinstance(v, dict) for v in saved.values())


def test_defaults_that_differ_between_the_commands_are_in_their_tables():
    from drwkv.training.config import SharedConfig

    train, lifelong = TrainConfig(), LifelongConfig()
    differ = {f.name for f in dataclasses.fields(SharedConfig) if getattr(train, f.name) != getattr(lifelong, f.name)}
    assert differ == {"embed_dim", "n_layers", "head_size", "dataset_episodes", "eval_episodes"}
    assert differ <= set(TrainConfig.command_defaults) | set(LifelongConfig.command_defaults)
    assert (train.embed_dim, train.n_layers, train.head_size, train.dataset_episodes, train.eval_episodes) == \
        (64, 2, 32, 300, 20)
    assert (lifelong.embed_dim, lifelong.n_layers, lifelong.head_size, lifelong.dataset_episodes,
            lifelong.eval_episodes) == (128, 3, 64, 100, 10)


def test_a_defaults_table_names_only_inherited_fields():
    from drwkv.training.config import SharedConfig, with_defaults

    with pytest.raises(TypeError, match="'embed_dims' is not a field of its parts"):
        with_defaults(embed_dims=3)(type("Bad", (SharedConfig,), {}))
    with pytest.raises(TypeError, match="'seed' is its own field"):  # declared again: give its default there
        with_defaults(seed=3)(type("Bad", (SharedConfig,), {"__annotations__": {"seed": "int"}, "seed": 1}))


@pytest.mark.parametrize("config_cls, presets", [(TrainConfig, {"p": {}}), (LifelongConfig, {"p": {}})])
def test_every_flag_has_a_help_line_with_its_default(config_cls, presets):
    from drwkv.flags import build_parser, field_comments

    comments = field_comments(config_cls)
    assert all(comments.values()), [name for name, text in comments.items() if not text]
    text = " ".join(build_parser(config_cls, presets).format_help().split())
    assert "--learning-rate FLOAT AdamW's learning rate after the warmup (default: 0.0008)" in text
    if config_cls is LifelongConfig:  # the command's own default from its table, the part's comment
        assert "(default: 100)" in text and "--tasks INT,... the D'Claw valves in the order" in text


def test_the_experts_flags_have_help_lines_too():
    from drwkv.experts.config import ExpertTrainConfig, LevelsConfig
    from drwkv.flags import field_comments

    for config_cls in (ExpertTrainConfig, LevelsConfig):
        comments = field_comments(config_cls)
        assert all(comments.values()), [name for name, text in comments.items() if not text]


def test_tuples_are_one_comma_separated_list_on_every_command(capsys):
    from drwkv.lifelong import PRESETS as LIFELONG_PRESETS

    assert config_from_args(["--target-returns", "3600,1800", "--eval-at", "5"]).target_returns == (3600.0, 1800.0)
    assert config_from_args(["--target-returns", ""]).target_returns == ()
    lifelong = config_from_args(["--tasks", "2,0", "--no-published-score"], "", LifelongConfig, LIFELONG_PRESETS)
    assert lifelong.tasks == (2, 0) and lifelong.published_score is False
    with pytest.raises(SystemExit):
        config_from_args(["--eval-at", "2", "5"])
    assert "--eval-at takes one comma-separated list, e.g. --eval-at 1,2,3" in capsys.readouterr().err


def test_the_sweep_takes_the_same_syntax_with_several_values(tmp_path):
    from drwkv.sweep.__main__ import build_parser as sweep_parser

    args = vars(sweep_parser().parse_args(["lifelong", "--out", str(tmp_path), "--tasks", "0,1", "2,3",
                                           "--reset-optimizer", "--no-reset-optimizer", "--kind", "dt"]))
    assert args["field:tasks"] == [(0, 1), (2, 3)]
    assert args["field:reset_optimizer"] == [True, False]
    assert args["field:kind"] == ["dt"]
    assert "field:published_score" not in args  # an unset flag leaves the config's default
    help_text = " ".join(sweep_parser().format_help().split())
    assert "drwkv.lifelong" in help_text


def test_lifelong_normalisations_are_the_assemblys():
    import drwkv.lifelong
    from drwkv.training.assembly import NORMALIZATIONS

    assert drwkv.lifelong.NORMALIZATIONS is NORMALIZATIONS
    assert LifelongConfig(normalization="none").normalization == "none"
    with pytest.raises(ValueError, match=r"normalization must be one of \('global', 'per-task', 'none'\)"):
        LifelongConfig(normalization="task")


def test_a_config_file_that_is_a_directory_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match=f"config file {tmp_path} is a directory, not a JSON file"):
        config_from_args(["--config", str(tmp_path)])
