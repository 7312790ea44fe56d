"""TrainConfig.other_eval_modes: the same evaluation in further modes beside the headline one, and the sweep
columns that report them (the locomotion recipes evaluate DRWKV in window mode, the headline, and recurrently)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from datagen import synthetic_dataset

from drwkv.datasets import write_d4rl
from drwkv.sweep.commands import get_command
from drwkv.train import main as train_main
from drwkv.training.config import TrainConfig


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "synthetic.hdf5"
    write_d4rl(synthetic_dataset(), path)
    return path


def test_a_drwkv_run_is_evaluated_in_both_modes_with_window_the_headline(dataset_file, tmp_path):
    out = tmp_path / "run"
    argv = ["--dataset", str(dataset_file), "--out", str(out), "--kind", "drwkv6", "--embed-dim", "16", "--n-layers", "1",
            "--head-size", "8", "--batch-size", "8", "--updates", "6", "--warmup-steps", "2", "--eval-every", "0",
            "--eval-at", "3", "--eval-episodes", "2", "--target-returns", "50,20", "--eval-mode", "window",
            "--other-eval-modes", "recurrent", "--no-progress", "--no-tensorboard"]
    assert train_main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eval_mode"] == "window" and set(summary["per_mode"]) == {"recurrent"}
    recurrent = summary["per_mode"]["recurrent"]
    assert [r["target_return"] for r in recurrent] == [50.0, 20.0] and all(r["step"] == 6 for r in recurrent)
    with (out / "eval_other_modes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["eval_mode"], r["step"], r["target_return"]) for r in rows] == [
        ("recurrent", "3", "50.0"), ("recurrent", "3", "20.0"), ("recurrent", "6", "50.0"), ("recurrent", "6", "20.0")]
    metrics = get_command("train").metrics(out)
    assert metrics["eval_return_mean"] == summary["eval_return_mean"]
    assert metrics["normalized_score_window"] == summary["normalized_score"]
    assert metrics["normalized_score_recurrent"] == recurrent[0]["normalized_score"]
    assert metrics["normalized_score_target2"] == summary["per_target"][1]["normalized_score"]
    # the training cost columns a sweep shows (the T-maze recipe's time per update and memory)
    assert metrics["ms_per_update"] == summary["ms_per_update"] > 0
    assert metrics["train_rss_increase_mb"] == summary["train_rss_increase_mb"] is not None


def test_bad_other_eval_modes_are_refused():
    with pytest.raises(ValueError, match="other_eval_modes must be among"):
        TrainConfig(other_eval_modes=("greedy",))
    with pytest.raises(ValueError, match="'dt' has no recurrent mode"):
        TrainConfig(kind="dt", other_eval_modes=("recurrent",))


def test_the_locomotion_recipes_evaluate_drwkv_in_both_modes_and_at_both_targets():
    from drwkv.sweep.__main__ import build_parser, spec_from_args
    from drwkv.sweep.spec import expand

    command = get_command("train")
    for level in ("medium", "medium-replay", "medium-expert"):
        args = build_parser().parse_args(["train", "--config", f"locomotion-{level}", "--out", "/tmp/unused"])
        trials = expand(spec_from_args(args, command), command, Path("/tmp/unused"), 1)
        assert len(trials) == 36
        for trial in trials:
            c = trial.config
            assert (c.n_layers, c.init, c.embed_dim, c.batch_size, c.updates, c.eval_at) == (3, "rwkv-lm", 128, 64,
                                                                                              10_000, (5000,))
            assert c.eval_mode == "window" and c.target_returns[0] == 12_000
            assert c.other_eval_modes == (() if c.kind == "dt" else ("recurrent",))
        corl = {t.config.dataset.split("-")[0]: t.config.target_returns[-1] for t in trials}
        assert corl == {"hopper": 3600, "halfcheetah": 12000, "walker2d": 5000}
