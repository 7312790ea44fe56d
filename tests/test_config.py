"""Run configs: boolean flags, and the start-up validation of every value (before any data is built)."""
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
        with pytest.raises(SystemExit):  # a value is not taken (it used to be, and any text was accepted)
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
