"""drwkv.policy.Policy: loads a run directory, acts in a D'Claw episode exactly as the evaluator does,
runs without datasets or gymnasium, and refuses bad input and corrupt files clearly."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from drwkv.models import make_model
from drwkv.policy import Policy

TARGET, REWARD_SCALE = 40.0, 0.1


pytestmark = pytest.mark.usefixtures("one_thread")


def write_run(directory, kind, state_dim, act_dim, seed=0, **config):
    """A run directory as `python -m drwkv.train` leaves it: model.pt and policy.json."""
    torch.manual_seed(seed)
    model = make_model(kind, state_dim, act_dim, embed_dim=32, n_layers=2, head_size=16, mix_lora_rank=4,
                       decay_lora_rank=4, n_heads=2, context_len=5, max_ep_len=64, **config).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    directory.mkdir(parents=True, exist_ok=True)
    model.save(directory / "model.pt")
    g = np.random.default_rng(seed)
    normalizer = {"mean": g.normal(size=state_dim).tolist(), "std": (1 + g.random(state_dim)).tolist()}
    (directory / "policy.json").write_text(json.dumps(
        {"normalizer": normalizer, "reward_scale": REWARD_SCALE, "target_returns": [TARGET, 2 * TARGET]}))
    return model, normalizer


@pytest.mark.parametrize("kind", ["drwkv6", "drwkv4", "dt"])
def test_policy_acts_in_a_dclaw_episode_as_the_evaluator_does(kind, tmp_path, monkeypatch):
    import gymnasium as gym

    from drwkv.datasets.registry import gym_id
    from drwkv.training import evaluation
    from drwkv.training.segments import StateNormalizer

    env_id = gym_id("dclaw-T0")
    env_kwargs = evaluation.eval_env_kwargs(env_id, 0.1)
    probe = gym.make(env_id, **env_kwargs)
    state_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    model, normalizer = write_run(tmp_path / "run", kind, state_dim, act_dim)

    class Recording(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.actions = []

        def step(self, action):
            self.actions.append(np.array(action, copy=True))
            return self.env.step(action)

    recorded = Recording(gym.make(env_id, **env_kwargs))
    monkeypatch.setattr(evaluation, "_envs", lambda env_id, count, kwargs: [recorded])
    result = evaluation.evaluate_model(model, env_id, StateNormalizer.from_dict(normalizer), REWARD_SCALE, TARGET,
                                       episodes=1, seed=7, env_kwargs=env_kwargs)

    policy = Policy.load(tmp_path / "run", action_low=probe.action_space.low, action_high=probe.action_space.high)
    assert policy.target_return == TARGET  # the run's first evaluation target
    env = gym.make(env_id, **env_kwargs)
    obs, _ = env.reset(seed=7)
    reward, taken, total = 0.0, [], 0.0
    for _ in range(int(result.lengths[0])):
        action = policy.act(obs, reward)
        taken.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        if terminated or truncated:
            break
    assert len(taken) == len(recorded.actions) == result.lengths[0] > 1
    np.testing.assert_array_equal(np.stack(taken), np.stack(recorded.actions))
    assert total == pytest.approx(result.returns[0])
    # reset() starts the same episode over: the same actions again
    policy.reset()
    obs, _ = env.reset(seed=7)
    np.testing.assert_array_equal(policy.act(obs), taken[0])


def test_policy_runs_without_datasets_or_gymnasium(tmp_path):
    write_run(tmp_path / "run", "drwkv5", 6, 2)
    script = textwrap.dedent(f"""
        import importlib.abc, sys
        class Refuse(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("gymnasium", "mujoco", "minari") or name.startswith(
                        ("drwkv.datasets", "drwkv.training", "drwkv_envs")):
                    raise ImportError("refused in this test: " + name)
        sys.meta_path.insert(0, Refuse())
        import numpy as np
        from drwkv.policy import Policy
        policy = Policy.load({str(tmp_path / "run")!r})
        policy.reset()
        actions = [policy.act(np.full(6, 0.1 * t), reward=1.0) for t in range(5)]
        assert all(a.shape == (2,) and np.isfinite(a).all() for a in actions)
        print("acted", len(actions))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "acted 5" in done.stdout


def test_bad_observations_raise_before_the_state_changes(tmp_path):
    write_run(tmp_path / "run", "drwkv6", 4, 2)
    policy, twin = Policy.load(tmp_path / "run"), Policy.load(tmp_path / "run")
    observations = np.random.default_rng(0).normal(size=(4, 4))
    for obs in observations[:2]:
        policy.act(obs, 0.5)
        twin.act(obs, 0.5)
    for bad, message in ((np.zeros(5), r"shape \(4,\)"), (np.zeros((1, 4)), r"shape \(4,\)"),
                         (np.array([0.0, np.nan, 0, 0]), "NaN or inf"), (np.array([0.0, 0, np.inf, 0]), "NaN or inf")):
        with pytest.raises(ValueError, match=message):
            policy.act(bad, 0.5)
    with pytest.raises(ValueError, match="reward must be finite"):
        policy.act(observations[2], float("nan"))
    # the refused calls left no trace: both policies go on identically
    for obs in observations[2:]:
        np.testing.assert_array_equal(policy.act(obs, 0.5), twin.act(obs, 0.5))


def test_load_fails_clearly_on_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="model.pt not found"):
        Policy.load(tmp_path)
    write_run(tmp_path / "run", "drwkv4", 4, 2)
    model_bytes = (tmp_path / "run" / "model.pt").read_bytes()
    (tmp_path / "run" / "model.pt").write_bytes(model_bytes[: len(model_bytes) // 2])  # truncated
    with pytest.raises(ValueError, match="not a readable drwkv.models checkpoint"):
        Policy.load(tmp_path / "run")
    (tmp_path / "run" / "model.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="not a readable drwkv.models checkpoint"):
        Policy.load(tmp_path / "run" / "model.pt")
    (tmp_path / "run" / "model.pt").write_bytes(model_bytes)
    (tmp_path / "run" / "policy.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a valid policy file"):
        Policy.load(tmp_path / "run")
    (tmp_path / "run" / "policy.json").write_text(json.dumps({"normalizer": {"mean": [0] * 3, "std": [1] * 3},
                                                              "reward_scale": 1, "target_returns": [1]}))
    with pytest.raises(ValueError, match=r"state_mean must have shape \(4,\)"):
        Policy.load(tmp_path / "run")
    (tmp_path / "run" / "policy.json").unlink()
    with pytest.raises(FileNotFoundError, match="policy.json not found"):
        Policy.load(tmp_path / "run")
