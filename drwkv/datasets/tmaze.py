"""T-maze datasets (``tmaze-L{L}``): a scripted oracle with action noise, and a share of wrong-turn episodes.

The oracle walks the corridor of ``drwkv/TMaze-v0`` at full speed and turns to the cued side. Its
actions carry Gaussian noise (``ACTION_NOISE``, clipped to the action box); in the corridor its turn
dimension is pure noise, independent of the cue, so no action before the junction tells which way to
turn: only the cue at t = 0 does. A ``WRONG_TURN_SHARE`` of the episodes, drawn independently of the cue,
turns to the other side, so returns split into about 0.9 (right) and -0.1 (wrong) and the
return-to-go a model is conditioned on has something to separate.

Builds are deterministic: episode ``i`` resets with seed ``seed * 1_000_000 + i`` (the cue) and draws
its noise and its wrong-turn coin from ``default_rng([seed, i])``. The cached file is keyed by L, the
number of episodes, the seed and ``BUILD_VERSION``. The dataset records its L (``extra["corridor_length"]``
and the environment's ``length`` keyword), so evaluation rebuilds the same maze and a run whose
environment has another L refuses it.
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from drwkv.datasets.cache import cache_dir, cached_build
from drwkv.datasets.rollouts import SEED_BLOCK, reported_success
from drwkv.datasets.trajectories import DatasetMetadata, TrajectoryDataset

TMAZE_ID = "drwkv/TMaze-v0"
NAME = re.compile(r"^tmaze-L(\d+)$")
DEFAULT_EPISODES = 1000
# Std of the oracle's Gaussian action noise. Its variance is the loss's floor on every corridor step and
# the gradient noise that drowns the one junction step per episode: at L = 40, DRWKV6 K=L learned the turn
# by update 400 with 0.05 and not in 800 with 0.2. A forward action never stalls at 0.05 (a 20-sigma draw).
ACTION_NOISE = 0.05
WRONG_TURN_SHARE = 0.25
BUILD_VERSION = 2  # bump when the builder's arrays or metadata change (2: action noise 0.05)


def dataset_name(length: int) -> str:
    return f"tmaze-L{length}"


def parse_name(name: str) -> int | None:
    """The corridor length of a ``tmaze-L{L}`` dataset name, or None for any other name."""
    match = NAME.match(name)
    return int(match.group(1)) if match else None


def oracle_action(observation: np.ndarray, cue: int, wrong: bool, rng: np.random.Generator) -> np.ndarray:
    """Forward at full speed; at the junction, turn to ``cue``'s side (the other one if ``wrong``)."""
    at_junction = observation[2] > 0.5
    turn = (-cue if wrong else cue) if at_junction else 0.0
    noise = rng.standard_normal(2) * ACTION_NOISE
    return np.clip(np.array([1.0, turn]) + noise, -1.0, 1.0).astype(np.float32)


def _episode(env: gym.Env, seed: int, index: int) -> dict:
    rng = np.random.default_rng([seed, index])
    wrong = bool(rng.random() < WRONG_TURN_SHARE)
    observation, info = env.reset(seed=seed * SEED_BLOCK + index)
    cue = int(observation[0])  # shown at t = 0 only
    steps: dict[str, list] = {"obs": [], "next_obs": [], "act": [], "rew": [], "term": [], "trunc": []}
    done = False
    while not done:
        action = oracle_action(observation, cue, wrong, rng)
        next_observation, reward, terminated, truncated, info = env.step(action)
        for key, value in zip(steps, (observation, next_observation, action, reward, terminated, truncated)):
            steps[key].append(value)
        observation, done = next_observation, terminated or truncated
    steps["success"] = reported_success(info)
    return steps


def build_tmaze(length: int, episodes: int = DEFAULT_EPISODES, seed: int = 0) -> TrajectoryDataset:
    """``episodes`` oracle episodes in a T-maze of ``length`` cells (see the module docstring)."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"build_tmaze: episodes must be an int >= 1, got {episodes!r}")
    import drwkv  # noqa: F401  (registers drwkv/TMaze-v0)

    env = gym.make(TMAZE_ID, length=length)  # the env checks the length
    started = time.perf_counter()
    parts = [_episode(env, seed, i) for i in range(episodes)]
    env.close()
    unwrapped = env.unwrapped
    full_speed_cost = unwrapped.step_cost * length  # L steps at full speed, the turn included
    successes = np.array([p["success"] for p in parts], bool)
    return TrajectoryDataset(
        observations=np.concatenate([np.stack(p["obs"]) for p in parts]).astype(np.float32),
        next_observations=np.concatenate([np.stack(p["next_obs"]) for p in parts]).astype(np.float32),
        actions=np.concatenate([np.stack(p["act"]) for p in parts]),
        rewards=np.concatenate([np.asarray(p["rew"], np.float32) for p in parts]),
        terminals=np.concatenate([np.asarray(p["term"], bool) for p in parts]),
        timeouts=np.concatenate([np.asarray(p["trunc"], bool) for p in parts]),
        metadata=DatasetMetadata(
            name=dataset_name(length), env_id=TMAZE_ID,
            source=f"drwkv.data: {episodes} episodes of the scripted T-maze oracle",
            # Normalised score: 0 = always the wrong turn, 100 = always the right one (chance: 50).
            ref_min_score=-full_speed_cost, ref_max_score=1.0 - full_speed_cost,
            env_kwargs={"length": length},
            extra={"corridor_length": length, "episodes": episodes, "seed": seed, "action_noise": ACTION_NOISE,
                   "wrong_turn_share": WRONG_TURN_SHARE, "success_rate": float(successes.mean()),
                   "rollout_seconds": round(time.perf_counter() - started, 3)},
        ),
    )


def tmaze_dataset_path(length: int, episodes: int, seed: int, cache: Path) -> Path:
    return cache / "datasets" / f"tmaze-L{length}-{episodes}ep-seed{seed}-b{BUILD_VERSION}.hdf5"


def tmaze_dataset(length: int, episodes: int = DEFAULT_EPISODES, seed: int = 0, cache: str | Path | None = None,
                  force: bool = False, progress: bool = False) -> TrajectoryDataset:
    """The ``tmaze-L{length}`` dataset: loaded from the cache, or built into it."""
    from drwkv_envs.tmaze import check_length

    path = tmaze_dataset_path(check_length(length), episodes, seed, cache_dir(cache))
    return cached_build(path, lambda: build_tmaze(length, episodes, seed), force, progress)
