"""Evaluation by rollouts: the decision model acts one step at a time with its recurrent policy.

All episodes of an evaluation run side by side as one batch (one environment each, stepped in lock
step), so the model's per-step cost is paid once per step for the whole batch. Episode ``i`` resets
with seed ``seed + i``: an evaluation is exactly reproducible and independent of the training seed.
DT re-runs its K-step window; DRWKV either carries its recurrent state through the episode or re-runs
the window like DT (``EVAL_MODES``, see ``history_kwargs``). The return-to-go fed to
the model starts at the target return and falls by each reward received (Decision Transformer's
conditioning), scaled as in training.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from drwkv.datasets.rollouts import reported_success
from drwkv.training.segments import StateNormalizer


@dataclass
class EvalResult:
    target_return: float
    returns: np.ndarray  # (episodes,)
    lengths: np.ndarray  # (episodes,)
    successes: np.ndarray | None  # (episodes,) bool, where the environment reports success
    policy_seconds: float = 0.0  # time in the model's step/push_action calls, summed over the evaluation
    policy_calls: int = 0  # batched steps taken (each acts for every running episode)

    @property
    def return_mean(self) -> float:
        return float(self.returns.mean())

    @property
    def return_std(self) -> float:
        return float(self.returns.std())

    @property
    def success_rate(self) -> float | None:
        return None if self.successes is None else float(self.successes.mean())


# Environments are kept between evaluations (building a MuJoCo model costs far more than an episode);
# every episode starts with reset(seed=...), so reuse changes no result.
_ENV_POOL: dict[tuple[str, str], list[gym.Env]] = {}


def _envs(env_id: str, count: int, env_kwargs: dict | None) -> list[gym.Env]:
    pool = _ENV_POOL.setdefault((env_id, repr(sorted((env_kwargs or {}).items()))), [])
    while len(pool) < count:
        pool.append(gym.make(env_id, **(env_kwargs or {})))
    return pool[:count]


def eval_env_kwargs(env_id: str, dclaw_reset_noise: float, recorded: dict | None = None) -> dict:
    """Keyword arguments for the evaluation environments: ``recorded``, the settings the dataset was
    recorded with (``DatasetMetadata.env_make_kwargs()``: constructor kwargs and time limit), then the
    D'Claw reset noise. The D'Claw fixed task is deterministic, so a deterministic policy would repeat one
    episode and its "success rate" would be 0 or 1; a little reset noise on the fingers makes it a rate.
    Other environments keep their own reset noise."""
    kwargs = dict(recorded or {})
    if env_id.startswith("drwkv/DClaw") and dclaw_reset_noise > 0:
        kwargs["reset_noise_scale"] = float(dclaw_reset_noise)
    return kwargs


# How a policy acts at evaluation. ``recurrent``: Decision-RWKV carries its fixed-size state through the
# whole episode, one O(1) step per action (the deployment the project promises). ``window``: every action
# re-runs the last K steps from the zero state, the context the model was trained on (the published
# Decision-RWKV code, and CORL's DT).
EVAL_MODES = ("recurrent", "window")


def resolve_eval_mode(kind: str, mode: str | None) -> str:
    """``mode`` checked against the model kind; None = DT's window, and the recurrent step for DRWKV."""
    if mode is None:
        return "window" if kind == "dt" else "recurrent"
    if mode not in EVAL_MODES:
        raise ValueError(f"eval_mode must be one of {EVAL_MODES}, got {mode!r}")
    if kind == "dt" and mode == "recurrent":
        raise ValueError("eval_mode 'recurrent' needs a recurrent model: 'dt' is evaluated over its K-step window "
                         "(the context it was trained on); use --eval-mode window or a drwkv kind")
    return mode


def history_kwargs(model, mode: str | None = None) -> dict:
    """How much history the policy keeps in ``mode`` (see EVAL_MODES). DT always attends over the last K
    steps, as CORL evaluates it (beyond K its attention would see spans it never saw in training)."""
    config = model.config
    return {"window": config.context_len} if resolve_eval_mode(config.kind, mode) == "window" else {}


@torch.inference_mode()
def evaluate_model(model, env_id: str, normalizer: StateNormalizer, reward_scale: float, target_return: float,
                   episodes: int, seed: int, env_kwargs: dict | None = None, mode: str | None = None) -> EvalResult:
    """Runs ``episodes`` seeded episodes of ``env_id`` with ``model`` acting one step at a time in
    ``mode`` (EVAL_MODES; None = the kind's default)."""
    import drwkv  # noqa: F401  (registers the D'Claw environments)

    envs = _envs(env_id, episodes, env_kwargs)
    was_training = model.training
    try:
        low = torch.as_tensor(envs[0].action_space.low, dtype=torch.float32)
        high = torch.as_tensor(envs[0].action_space.high, dtype=torch.float32)
        obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]).astype(np.float32)
        model.eval()
        state = model.initial_state(episodes, **history_kwargs(model, mode))
        policy_seconds, policy_calls = 0.0, 0
        returns = np.zeros(episodes, np.float64)
        lengths = np.zeros(episodes, np.int64)
        successes: list[bool | None] = [None] * episodes
        active = np.ones(episodes, bool)
        t = 0
        while active.any():
            rtg = torch.from_numpy(((target_return - returns) * reward_scale).astype(np.float32))
            states = torch.from_numpy(normalizer(obs))
            timesteps = torch.full((episodes,), t, dtype=torch.int64)
            start = time.perf_counter()
            actions, state = model.step(state, rtg, states, timesteps)
            actions = torch.maximum(torch.minimum(actions.float(), high), low)
            state = model.push_action(state, actions)
            policy_seconds += time.perf_counter() - start
            policy_calls += 1
            actions_np = actions.numpy()
            for i in np.flatnonzero(active):
                obs_i, reward, terminated, truncated, info = envs[i].step(actions_np[i])
                obs[i] = obs_i
                returns[i] += reward
                lengths[i] += 1
                if terminated or truncated:
                    active[i] = False
                    successes[i] = reported_success(info)
            t += 1
    finally:
        model.train(was_training)
    known = [s for s in successes if s is not None]
    return EvalResult(
        target_return=float(target_return),
        returns=returns,
        lengths=lengths,
        successes=np.asarray(successes, bool) if len(known) == episodes else None,
        policy_seconds=policy_seconds,
        policy_calls=policy_calls,
    )
