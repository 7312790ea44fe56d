"""The T-maze memory task: drwkv/TMaze-v0 (spaces, cue, turn, reward, seeding, time limit, bad input), its
oracle datasets (deterministic, cached, cue-free before the junction, recording L), the L check of a run,
the data command, the sweep recipe, and a tiny end-to-end training run that reports success."""
from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import drwkv  # noqa: F401  (registers the ids)
from drwkv.data import main as data_main
from drwkv.datasets import read_d4rl
from drwkv.datasets.tmaze import ACTION_NOISE, WRONG_TURN_SHARE, build_tmaze, parse_name, tmaze_dataset, tmaze_dataset_path
from drwkv.training.assembly import check_env_matches
from drwkv.training.datasets import is_dataset_name, open_dataset
from drwkv_envs.tmaze import DEFAULT_LENGTH, TMazeEnv, time_limit

ENV_ID = "drwkv/TMaze-v0"
FORWARD_UP, FORWARD_DOWN = np.array([1.0, 1.0], np.float32), np.array([1.0, -1.0], np.float32)


def walk(env, turn: np.ndarray):
    """Full speed to the junction, then ``turn``; returns the observations, rewards and the last info."""
    observations, rewards = [], []
    done, info = False, {}
    while not done:
        observation, reward, terminated, truncated, info = env.step(turn)
        observations.append(observation)
        rewards.append(reward)
        done = terminated or truncated
    return np.array(observations), np.array(rewards), info, terminated, truncated


# --- the environment -----------------------------------------------------------------------------------
@pytest.mark.parametrize("length", [2, 7, 300])
def test_check_env_passes(length):
    check_env(TMazeEnv(length), skip_render_check=True)
    check_env(gym.make(ENV_ID, length=length).unwrapped, skip_render_check=True)


def test_cue_only_at_the_first_step_position_and_junction_flag():
    env = gym.make(ENV_ID, length=5)
    first, info = env.reset(seed=0, options={"cue": -1})
    assert first.tolist() == [-1.0, 0.0, 0.0] and info["cue"] == -1 and info["success"] is False
    observations, rewards, info, terminated, truncated = walk(env, FORWARD_DOWN)
    # 4 moves to the junction (cell 4), then the turn: L = 5 steps in all
    assert len(observations) == 5 and terminated and not truncated
    assert (observations[:, 0] == 0).all()  # the cue never shows again
    np.testing.assert_allclose(observations[:, 1], [0.25, 0.5, 0.75, 1.0, 1.0])
    assert observations[:, 2].tolist() == [0, 0, 0, 1, 1]
    assert info["turned"] == "down" and info["success"] is True


@pytest.mark.parametrize("cue, turn, correct", [(1, FORWARD_UP, True), (1, FORWARD_DOWN, False),
                                                (-1, FORWARD_DOWN, True), (-1, FORWARD_UP, False)])
def test_reward_one_for_the_cued_side_and_a_step_cost(cue, turn, correct):
    env = gym.make(ENV_ID, length=10)
    env.reset(seed=1, options={"cue": cue})
    _, rewards, info, terminated, _ = walk(env, turn)
    cost = 0.1 / 10  # the default: a walk at full speed costs 0.1 in all
    np.testing.assert_allclose(rewards[:-1], -cost)
    np.testing.assert_allclose(rewards[-1], (1.0 if correct else 0.0) - cost)
    np.testing.assert_allclose(rewards.sum(), (0.9 if correct else -0.1), atol=1e-12)
    assert terminated and info["success"] is correct and info["is_success"] is correct


def test_turn_dimension_matters_only_at_the_junction_and_standing_still_moves_nothing():
    env = TMazeEnv(4)
    env.reset(seed=0, options={"cue": 1})
    for action in ([1.0, -1.0], [0.0, 1.0], [-1.0, -1.0]):  # forward, stay, stay
        _, _, terminated, _, _ = env.step(np.array(action, np.float32))
        assert not terminated
    assert env.position == 1
    for _ in range(3):  # to cell 2, to the junction (cell 3), the turn
        _, _, terminated, _, _ = env.step(FORWARD_UP)
    assert terminated
    with pytest.raises(RuntimeError, match="has ended"):
        env.step(FORWARD_UP)


def test_seeding_is_reproducible_and_both_cues_occur():
    env = gym.make(ENV_ID, length=3)
    cues = [env.reset(seed=s)[0][0] for s in range(40)]
    assert cues == [env.reset(seed=s)[0][0] for s in range(40)]
    assert set(cues) == {1.0, -1.0}
    assert abs(np.mean(cues)) < 0.5


def test_time_limit_truncates_at_twice_the_length():
    env = gym.make(ENV_ID, length=6)
    assert time_limit(6) == 12
    env.reset(seed=0)
    for step in range(1, 13):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))  # never moves
        assert not terminated and truncated == (step == 12)
    assert info["success"] is False
    assert gym.make(ENV_ID).unwrapped.length == DEFAULT_LENGTH


@pytest.mark.parametrize("length", [1, 0, -5, 2.5, 20.0, "20", True, None])
def test_bad_length_is_a_clear_error(length):
    with pytest.raises(ValueError, match="TMazeEnv: length must be an integer >= 2, got"):
        gym.make(ENV_ID, length=length)


def test_bad_action_and_options_are_clear_errors():
    env = TMazeEnv(3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(2,\), got \(3,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="cue must be 1 or -1, got 0"):
        env.reset(options={"cue": 0})
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"side": 1})
    with pytest.raises(ValueError, match="step_cost must be a number in"):
        TMazeEnv(3, step_cost=-0.1)


# --- datasets ------------------------------------------------------------------------------------------
def test_oracle_dataset_is_deterministic_and_holds_both_outcomes():
    a, b = build_tmaze(6, episodes=200, seed=3), build_tmaze(6, episodes=200, seed=3)
    for key, values in a.arrays().items():
        np.testing.assert_array_equal(values, b.arrays()[key])
    assert not np.array_equal(a.actions, build_tmaze(6, episodes=200, seed=4).actions)
    assert (a.episode_lengths == 6).all() and a.terminals.sum() == 200 and not a.timeouts.any()
    success = a.metadata.extra["success_rate"]
    assert abs(success - (1 - WRONG_TURN_SHARE)) < 0.1  # the wrong-turn share, and little else
    np.testing.assert_allclose(sorted(set(np.round(a.episode_returns, 6))), [-0.1, 0.9])
    assert a.metadata.extra["corridor_length"] == 6 and a.metadata.env_kwargs == {"length": 6}
    assert a.normalized_score(np.array([0.9, -0.1])).tolist() == pytest.approx([100.0, 0.0])


def test_only_the_cue_tells_the_turn():
    data = build_tmaze(8, episodes=300, seed=0)
    cues = data.observations[data.episode_starts, 0]
    junction = data.observations[:, 2] > 0.5
    corridor_turns = data.actions[~junction, 1]
    assert abs(corridor_turns.mean()) < 0.01 and 0.8 * ACTION_NOISE < corridor_turns.std() < 1.2 * ACTION_NOISE
    # before the junction the turn dimension is uncorrelated with the episode's cue
    per_step_cue = np.repeat(cues, data.episode_lengths)
    assert abs(np.corrcoef(per_step_cue[~junction], corridor_turns)[0, 1]) < 0.05
    assert (data.observations[~np.isin(np.arange(data.num_transitions), data.episode_starts), 0] == 0).all()
    # at the junction the turn follows the cue in the right-turn episodes
    right = data.episode_returns > 0.5
    assert (np.sign(data.actions[junction, 1][right]) == cues[right]).all()


def test_cached_build_and_names(tmp_path):
    first = tmaze_dataset(5, episodes=30, seed=0, cache=tmp_path)
    path = tmaze_dataset_path(5, 30, 0, tmp_path)
    assert path.is_file()
    stamp = path.stat().st_mtime_ns
    again = tmaze_dataset(5, episodes=30, seed=0, cache=tmp_path)
    assert path.stat().st_mtime_ns == stamp  # read, not rebuilt
    np.testing.assert_array_equal(first.actions, again.actions)
    assert again.metadata.name == "tmaze-L5" and again.metadata.env_kwargs == {"length": 5}
    assert parse_name("tmaze-L400") == 400 and parse_name("tmaze-400") is None
    assert is_dataset_name("tmaze-L7") and not is_dataset_name("tmaze-Lx")
    with pytest.raises(ValueError, match="length must be an integer >= 2, got 1"):
        open_dataset("tmaze-L1", cache_dir=str(tmp_path), progress=False)


def test_a_run_whose_maze_has_another_length_refuses_the_dataset(tmp_path):
    data = tmaze_dataset(5, episodes=20, seed=0, cache=tmp_path)
    check_env_matches(data)  # its own maze
    # an --env-id replaces the recorded environment (and its L) with the id's default maze
    other = read_d4rl(tmaze_dataset_path(5, 20, 0, tmp_path), env_id=ENV_ID)
    with pytest.raises(ValueError, match=f"T-maze of length L = 5, but {ENV_ID} has L = {DEFAULT_LENGTH}"):
        check_env_matches(other)


def test_data_command_builds_and_rejects_a_bad_length(tmp_path, capsys):
    assert data_main(["--cache-dir", str(tmp_path), "tmaze", "--length", "4", "--episodes", "10"]) == 0
    assert "| tmaze-L4 | 40 | 10 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="length must be an integer >= 2, got 1"):
        data_main(["--cache-dir", str(tmp_path), "tmaze", "--length", "1"])


# --- the recipe and a run ------------------------------------------------------------------------------
def test_recipe_expands_to_checked_trials(tmp_path):
    from drwkv.sweep.commands import get_command
    from drwkv.sweep.spec import expand, load_spec

    command = get_command("train")
    trials = expand(load_spec("tmaze", command), command, tmp_path, threads=1)
    assert {t.config.seed for t in trials} == {0, 1, 2}
    kinds: dict[int, set] = {}
    for trial in trials:
        config = trial.config
        length = parse_name(config.dataset)
        assert config.eval_episodes == 50 and config.target_returns == (0.9,) and config.max_ep_len >= length
        if config.kind == "dt":
            assert not config.state_carry and config.eval_mode is None  # over its K-step window
            # K = L samples whole episodes from step 0 (the cue in every segment), as the DRWKV lanes do
            assert config.segment_starts == ("episode" if config.context_len == length else "uniform") or (
                length == config.context_len == 20)
        else:  # DRWKV: trained on episode lanes, evaluated recurrently
            assert config.kind in ("drwkv6", "drwkv7") and config.state_carry
            assert config.eval_mode in (None, "recurrent") and config.segment_starts == "uniform"
        kinds.setdefault(length, set()).add((config.kind, config.context_len, config.segment_starts))
    assert len({t.name for t in trials}) == len(trials) == 51
    assert kinds == {20: {("dt", 20, "uniform"), ("dt", 20, "episode"), ("drwkv6", 20, "uniform"),
                          ("drwkv7", 20, "uniform")},
                     100: {("dt", 20, "uniform"), ("dt", 100, "episode"), ("drwkv6", 100, "uniform"),
                           ("drwkv6", 20, "uniform"), ("drwkv7", 100, "uniform")},
                     400: {("dt", 20, "uniform"), ("drwkv6", 400, "uniform"), ("drwkv6", 20, "uniform"),
                           ("drwkv7", 400, "uniform")},
                     1000: {("dt", 20, "uniform"), ("drwkv6", 1000, "uniform"), ("drwkv6", 20, "uniform"),
                            ("drwkv7", 1000, "uniform")}}


def test_tiny_run_reports_success(tmp_path):
    from drwkv.train import main as train_main

    out = tmp_path / "run"
    argv = ["--dataset", "tmaze-L4", "--cache-dir", str(tmp_path), "--kind", "drwkv6", "--context-len", "4",
            "--state-carry", "--embed-dim", "16", "--head-size", "8", "--n-layers", "1", "--batch-size", "4",
            "--updates", "3", "--eval-every", "0", "--eval-episodes", "6", "--reward-scale", "1",
            "--num-threads", "1", "--no-progress", "--no-tensorboard", "--out", str(out)]
    assert train_main(argv) == 0
    summary = json.loads((Path(out) / "summary.json").read_text())
    assert summary["dataset"] == "tmaze-L4" and summary["eval_mode"] == "recurrent"
    assert 0.0 <= summary["success_rate"] <= 1.0 and summary["eval_episodes"] == 6
