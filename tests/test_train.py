"""The single-task trainer: config layering, segment sampling, resumption, run outputs, bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from datagen import ENV_ID, synthetic_dataset

from drwkv.datasets import write_d4rl
from drwkv.train import main as train_main
from drwkv.train import run
from drwkv.training.config import PRESETS, TrainConfig, config_from_args
from drwkv.training.segments import SegmentSampler, StateNormalizer
from drwkv.training.trainer import masked_action_loss


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "synthetic.hdf5"
    write_d4rl(synthetic_dataset(), path)
    return path


def tiny_args(dataset: Path, out: Path, **extra) -> list[str]:
    settings = dict(dataset=dataset, out=out, kind="dt", embed_dim=16, n_layers=1, head_size=8, batch_size=8,
                    updates=12, warmup_steps=3, eval_every=0, eval_episodes=2, checkpoint_every=4, log_every=2,
                    progress=False, tensorboard=False)
    settings.update(extra)
    argv = []
    for key, value in settings.items():
        flag = key.replace("_", "-")
        if isinstance(value, bool):
            argv.append(f"--{flag}" if value else f"--no-{flag}")
        else:
            argv += [f"--{flag}", str(value)]
    return argv


# --- config ------------------------------------------------------------------------------------------
def test_config_layers_defaults_preset_file_flags(tmp_path):
    file = tmp_path / "c.json"
    file.write_text(json.dumps({"batch_size": 7, "updates": 9}))
    config = config_from_args(["--preset", "paper", "--config", str(file), "--updates", "11"])
    assert config.n_layers == PRESETS["paper"]["n_layers"] == 12  # from the preset
    assert config.batch_size == 7  # the file overrides the preset
    assert config.updates == 11  # the flag overrides the file
    assert config.target_returns == (12_000.0,)
    assert config_from_args([]).to_dict() == TrainConfig().to_dict()


def test_config_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="unknown model kind 'gpt'"):
        config_from_args(["--kind", "gpt"])
    file = tmp_path / "c.json"
    file.write_text(json.dumps({"batch_sise": 7}))
    with pytest.raises(ValueError, match="unknown settings"):
        config_from_args(["--config", str(file)])
    with pytest.raises(ValueError, match="updates must be >= 1"):
        TrainConfig(updates=0)


# --- segments ----------------------------------------------------------------------------------------
def test_segments_are_right_padded_with_exact_returns_to_go():
    data = synthetic_dataset(episodes=2, length=5)
    normalizer = StateNormalizer.fit(data.observations)
    sampler = SegmentSampler(data, context_len=4, reward_scale=0.5, normalizer=normalizer)
    batch = sampler.segments(np.array([1, 0]), np.array([3, 0]))
    # Episode 1 from step 3: two real steps (3, 4), two padded.
    assert batch.padding_mask.tolist() == [[True, True, False, False], [True, True, True, True]]
    assert batch.timesteps.tolist() == [[3, 4, 0, 0], [0, 1, 2, 3]]
    rewards = data.rewards[5:10].astype(np.float64)
    expected_rtg = 0.5 * np.array([rewards[3:].sum(), rewards[4:].sum()])
    np.testing.assert_allclose(batch.returns_to_go[0, :2].numpy(), expected_rtg, rtol=1e-6)
    assert torch.all(batch.states[0, 2:] == 0) and torch.all(batch.actions[0, 2:] == 0)
    np.testing.assert_allclose(batch.states[1].numpy(), normalizer(data.observations[:4]), rtol=1e-6)


def test_segment_sampling_is_proportional_to_length():
    short = synthetic_dataset(episodes=1, length=10, seed=1)
    long = synthetic_dataset(episodes=1, length=30, seed=2)
    sampler = SegmentSampler([short, long], 4, 1.0, StateNormalizer.fit(short.observations, enabled=False))
    np.testing.assert_allclose(sampler.episode_probs, [0.25, 0.75])
    rng = np.random.default_rng(0)
    starts = np.concatenate([sampler.sample(256, rng).timesteps[:, 0].numpy() for _ in range(8)])
    assert starts.max() == 29 and starts.min() == 0


def test_episode_segment_starts_begin_every_segment_at_step_zero():
    short = synthetic_dataset(episodes=1, length=10, seed=1)
    long = synthetic_dataset(episodes=1, length=30, seed=2)
    sampler = SegmentSampler([short, long], 40, 1.0, StateNormalizer.fit(short.observations, enabled=False),
                             starts="episode")
    rng = np.random.default_rng(0)
    batch = sampler.sample(512, rng)
    assert torch.all(batch.timesteps[:, 0] == 0)
    real = batch.padding_mask.sum(1).numpy()  # K = 40 holds either whole episode
    assert set(real.tolist()) == {10, 30}
    # each episode equally likely, not in proportion to length as with uniform starts
    assert abs((real == 10).mean() - 0.5) < 0.07
    np.testing.assert_array_equal(batch.states[real == 30][0, :30].numpy(), long.observations)
    with pytest.raises(ValueError, match="segment starts must be one of uniform, episode, got 'middle'"):
        SegmentSampler(short, 4, 1.0, StateNormalizer.fit(short.observations), starts="middle")


def test_segment_starts_are_checked_in_the_config(dataset_file, tmp_path, capsys):
    assert train_main(tiny_args(dataset_file, tmp_path / "a", segment_starts="middle")) == 2
    assert "segment_starts must be one of ('uniform', 'episode'), got 'middle'" in capsys.readouterr().err
    assert train_main(tiny_args(dataset_file, tmp_path / "b", kind="drwkv6", state_carry=True,
                                segment_starts="episode")) == 2
    assert "state_carry's lanes already walk whole episodes" in capsys.readouterr().err


def test_masked_loss_ignores_padding():
    pred, target = torch.zeros(1, 3, 2), torch.ones(1, 3, 2)
    target[0, 2] = 100.0  # a padded step with a huge error
    mask = torch.tensor([[True, True, False]])
    assert masked_action_loss(pred, target, mask).item() == pytest.approx(1.0)


# --- runs --------------------------------------------------------------------------------------------
def test_run_writes_its_outputs(dataset_file, tmp_path):
    out = tmp_path / "run"
    assert train_main(tiny_args(dataset_file, out, eval_every=6)) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("kind", "dataset", "seed", "updates", "eval_return_mean", "eval_return_std", "normalized_score",
                "wall_time_s"):
        assert key in summary
    assert summary["updates"] == 12 and summary["kind"] == "dt" and summary["normalized_score"] is None
    assert np.isfinite(summary["eval_return_mean"])
    # the training cost: time per update over the run, this session's peak memory and its training increase
    assert summary["ms_per_update"] == pytest.approx(1000 * summary["train_time_s"] / 12, abs=1.0)  # time: 2 decimals
    assert summary["train_peak_rss_mb"] > summary["train_rss_increase_mb"] >= 0
    for name in ("config.json", "checkpoint.pt", "metrics.csv", "eval.csv", "curves.png", "model.pt", "policy.json"):
        assert (out / name).is_file(), name
    eval_rows = (out / "eval.csv").read_text().strip().splitlines()
    assert len(eval_rows) == 1 + 2  # header, an evaluation at update 6 and one at the end


def _final_weights(out: Path) -> dict:
    return torch.load(out / "checkpoint.pt", weights_only=True)["model"]


def test_interrupted_run_resumes_to_the_same_result(dataset_file, tmp_path):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert train_main(tiny_args(dataset_file, straight)) == 0
    # The same run, stopped after 4 updates (a checkpoint), then started again with the full budget.
    assert train_main(tiny_args(dataset_file, resumed, updates=4)) == 0
    config = json.loads((resumed / "config.json").read_text())
    config["updates"] = 12
    (resumed / "config.json").write_text(json.dumps(config))
    assert train_main(tiny_args(dataset_file, resumed)) == 0
    a, b = _final_weights(straight), _final_weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = lambda p: [r.split(",")[:2] for r in (p / "metrics.csv").read_text().splitlines()]  # noqa: E731
    assert rows(straight) == rows(resumed)


def test_seeds_change_the_run_and_reproduce_it(dataset_file, tmp_path):
    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train_main(tiny_args(dataset_file, tmp_path / name, seed=seed, updates=4))
        runs[name] = _final_weights(tmp_path / name)
    same = lambda x, y: all(torch.equal(x[k], y[k]) for k in x)  # noqa: E731
    assert same(runs["a"], runs["b"]) and not same(runs["a"], runs["c"])


def test_resuming_with_other_settings_is_refused(dataset_file, tmp_path):
    out = tmp_path / "run"
    train_main(tiny_args(dataset_file, out, updates=4))
    with pytest.raises(ValueError, match="other settings"):
        run(config_from_args(tiny_args(dataset_file, out, learning_rate=0.1)))


def test_corrupt_checkpoint_gets_a_clear_error(dataset_file, tmp_path, capsys):
    out = tmp_path / "run"
    train_main(tiny_args(dataset_file, out, updates=4))
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert train_main(tiny_args(dataset_file, out, updates=8)) == 2  # continuing the finished run loads it
    err = capsys.readouterr().err
    assert "checkpoint" in err and "corrupt" in err


def test_dataset_that_does_not_match_its_environment(tmp_path, capsys):
    path = tmp_path / "wrong.hdf5"
    write_d4rl(synthetic_dataset(obs_dim=5), path)
    assert train_main(tiny_args(path, tmp_path / "run")) == 2
    assert "does not belong to this environment" in capsys.readouterr().err


def test_unknown_dataset_and_kind(tmp_path, capsys):
    assert train_main(["--dataset", "no-such-dataset", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "no-such-dataset" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_main(["--kind"])
    assert train_main(["--kind", "lstm"]) == 2
    assert "unknown model kind 'lstm'" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["dt", "drwkv4", "drwkv5", "drwkv6"])
def test_every_kind_trains_and_evaluates_recurrently(dataset_file, tmp_path, kind):
    out = tmp_path / kind
    assert train_main(tiny_args(dataset_file, out, kind=kind, updates=3, eval_episodes=1, eval_at="2")) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["kind"] == kind and summary["updates"] == 3 and np.isfinite(summary["eval_return_mean"])
    assert [int(r.split(",")[0]) for r in (out / "eval.csv").read_text().splitlines()[1:]] == [2, 3]


def test_dclaw_evaluation_noise_turns_one_repeated_episode_into_a_rate():
    from drwkv.models import make_model
    from drwkv.training.evaluation import eval_env_kwargs, evaluate_model

    torch.manual_seed(0)
    model = make_model("drwkv6", 21, 9, embed_dim=16, n_layers=1, head_size=8, context_len=5, max_ep_len=64)
    norm = StateNormalizer(np.zeros(21, np.float32), np.ones(21, np.float32))
    env = "drwkv/DClawTurnFixed-T0-v1"
    assert eval_env_kwargs("Hopper-v5", 0.1) == {} and eval_env_kwargs(env, 0.0) == {}
    exact = evaluate_model(model, env, norm, 0.01, 100.0, episodes=4, seed=0, env_kwargs=eval_env_kwargs(env, 0.0))
    noisy = evaluate_model(model, env, norm, 0.01, 100.0, episodes=4, seed=0, env_kwargs=eval_env_kwargs(env, 0.1))
    again = evaluate_model(model, env, norm, 0.01, 100.0, episodes=4, seed=0, env_kwargs=eval_env_kwargs(env, 0.1))
    assert np.ptp(exact.returns) == 0  # the exact fixed task: four copies of one episode
    assert np.ptp(noisy.returns) > 0  # noisy resets: four different episodes
    np.testing.assert_array_equal(noisy.returns, again.returns)  # and still seeded
    with pytest.raises(ValueError, match="dclaw_eval_noise"):
        TrainConfig(dclaw_eval_noise=0.9)
