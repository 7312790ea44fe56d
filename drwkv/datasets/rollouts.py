"""Deterministic batched rollouts of a numpy actor in gymnasium environments.

Episode ``i`` always resets its environment with seed ``seed * 1_000_000 + i`` and draws its action noise from its
own generator ``default_rng([seed, i])``, and episodes are stored in index order. The output therefore
does not depend on how many environments run side by side (``batch``), only on the seed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from drwkv.datasets.sac_actor import SquashedGaussianActor


# Environment seeds of different build seeds never overlap (builds stay below a million episodes).
SEED_BLOCK = 1_000_000


@dataclass
class RolloutResult:
    observations: np.ndarray
    next_observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    successes: np.ndarray | None  # per episode, when the environment reports info["success"]
    seconds: float

    def arrays(self) -> dict[str, np.ndarray]:
        return {"observations": self.observations, "next_observations": self.next_observations,
                "actions": self.actions, "rewards": self.rewards, "terminals": self.terminals,
                "timeouts": self.timeouts}


def reported_success(info: dict) -> bool | None:
    """The success flag an environment puts in ``info`` (``success`` or ``is_success``), if any."""
    for key in ("success", "is_success"):
        if key in info:
            return bool(info[key])
    return None


def rollout(
    make_env: Callable[[], gym.Env],
    actor: SquashedGaussianActor,
    seed: int,
    episodes: int | None = None,
    min_steps: int | None = None,
    sample: bool = True,
    batch: int = 16,
    progress: bool = False,
    description: str = "rollouts",
) -> RolloutResult:
    """Runs episodes 0, 1, ... until ``episodes`` are done, or until they hold ``min_steps`` steps.

    ``sample=True`` draws actions from the policy's distribution (how D4RL collected its data);
    ``sample=False`` uses the policy's mode (for evaluation).
    """
    if (episodes is None) == (min_steps is None):
        raise ValueError("rollout: give exactly one of episodes= or min_steps=")
    if (episodes is not None and episodes <= 0) or (min_steps is not None and min_steps <= 0):
        raise ValueError(f"rollout: episodes/min_steps must be positive, got {episodes}/{min_steps}")
    # One BLAS thread: the actor's products are tiny, and OpenBLAS's threads on a busy machine turn
    # a 60 us product into milliseconds of spinning.
    with threadpool_limits(limits=1, user_api="blas"):
        return _rollout(make_env, actor, seed, episodes, min_steps, sample, batch, progress, description)


def _rollout(make_env, actor, seed, episodes, min_steps, sample, batch, progress, description) -> RolloutResult:
    started = time.perf_counter()
    envs = [make_env() for _ in range(batch)]
    finished: dict[int, dict] = {}
    next_index = 0
    # Prefix of finished episodes (in index order) and its step count decide when to stop launching.
    prefix_episodes, prefix_steps = 0, 0

    def enough() -> bool:
        return prefix_episodes >= episodes if episodes is not None else prefix_steps >= min_steps

    slots: list[dict | None] = [None] * batch

    def launch(slot: int) -> None:
        nonlocal next_index
        if episodes is not None and next_index >= episodes:
            slots[slot] = None
            return
        observation, _ = envs[slot].reset(seed=seed * SEED_BLOCK + next_index)
        slots[slot] = {"index": next_index, "rng": np.random.default_rng([seed, next_index]),
                       "obs": [], "next_obs": [], "act": [], "rew": [], "term": [], "trunc": [],
                       "current": np.asarray(observation, dtype=np.float32), "success": None}
        next_index += 1

    bar = tqdm(total=episodes if episodes is not None else min_steps, desc=description,
               disable=not progress, unit="ep" if episodes is not None else "step", leave=False)
    for slot in range(batch):
        launch(slot)
    while not enough() and any(slots):
        active = [slot for slot in range(batch) if slots[slot] is not None]
        observations = np.stack([slots[slot]["current"] for slot in active])
        if sample:
            # Each episode draws its own noise so results do not depend on the batch layout.
            mean, std = actor.distribution(observations)
            noise = np.stack([slots[slot]["rng"].standard_normal(actor.act_dim, dtype=np.float32)
                              for slot in active])
            actions = actor.scale(np.tanh(mean + std * noise))
        else:
            actions = actor.act(observations)
        for row, slot in enumerate(active):
            state = slots[slot]
            next_observation, reward, terminated, truncated, info = envs[slot].step(actions[row])
            next_observation = np.asarray(next_observation, dtype=np.float32)
            state["obs"].append(state["current"])
            state["next_obs"].append(next_observation)
            state["act"].append(actions[row].astype(np.float32))
            state["rew"].append(float(reward))
            state["term"].append(bool(terminated))
            state["trunc"].append(bool(truncated))
            state["current"] = next_observation
            if terminated or truncated:
                state["success"] = reported_success(info)
                finished[state["index"]] = state
                while prefix_episodes in finished and not enough():
                    length = len(finished[prefix_episodes]["rew"])
                    prefix_steps += length
                    prefix_episodes += 1
                    bar.update(1 if episodes is not None else length)
                launch(slot)
    bar.close()
    for env in envs:
        env.close()

    kept = [finished[i] for i in range(prefix_episodes)]
    successes = [state["success"] for state in kept]
    return RolloutResult(
        observations=np.concatenate([np.stack(s["obs"]) for s in kept]),
        next_observations=np.concatenate([np.stack(s["next_obs"]) for s in kept]),
        actions=np.concatenate([np.stack(s["act"]) for s in kept]),
        rewards=np.concatenate([np.asarray(s["rew"], dtype=np.float32) for s in kept]),
        terminals=np.concatenate([np.asarray(s["term"], dtype=bool) for s in kept]),
        timeouts=np.concatenate([np.asarray(s["trunc"], dtype=bool) for s in kept]),
        episode_returns=np.asarray([sum(s["rew"]) for s in kept], dtype=np.float64),
        episode_lengths=np.asarray([len(s["rew"]) for s in kept], dtype=np.int64),
        successes=None if any(x is None for x in successes) else np.asarray(successes, dtype=bool),
        seconds=time.perf_counter() - started,
    )


def random_policy_returns(make_env: Callable[[], gym.Env], episodes: int, seed: int) -> np.ndarray:
    """Returns of a uniform random policy (the 'min' of a normalised score), seeded per episode."""
    env = make_env()
    returns = []
    for episode in range(episodes):
        rng = np.random.default_rng([seed, episode])
        env.reset(seed=seed * SEED_BLOCK + episode)
        total, done = 0.0, False
        while not done:
            action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            _, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return np.asarray(returns)
