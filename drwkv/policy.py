"""A trained decision model as a deployable policy: ``Policy.load(run_dir)``, ``reset()``, ``act(obs)``.

    policy = Policy.load("runs/dclaw-T0-drwkv6")      # a run directory, or the model.pt inside it
    policy.reset()                                     # a new episode (optionally reset(target_return=...))
    action = policy.act(observation)                   # then, after each env step:
    action = policy.act(observation, reward)           # reward = what the previous action earned

The policy holds everything acting needs besides the weights: the state normaliser, the reward scale and
the target return (the return-to-go fed to the model starts at the target and falls by every reward,
as in evaluation), the timestep and the model's recurrent state. It imports numpy, torch and
``drwkv.models`` only - no datasets, no gymnasium - so a robot's control loop can run it from a run
directory alone. Decision-RWKV models act through the fused C++ step (one op per action).

Bad input is refused before the state is touched: an observation of the wrong shape or with NaN/inf, or
a non-finite reward, raises ValueError and the episode can go on with the next good observation.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from drwkv.models import DecisionModel, load_model

__all__ = ["Policy"]

POLICY_FILE = "policy.json"  # written by `python -m drwkv.train` next to model.pt
MODEL_FILE = "model.pt"


class Policy:
    """One robot's policy: a decision model plus its normaliser, reward scale, target return and state.

    ``action_low``/``action_high`` (optional): bounds the actions are clipped to before they are taken
    and fed back to the model, as the evaluator clips them to the environment's action space.
    ``window``: re-run the last ``window`` steps each action instead of carrying the state (DT always
    keeps its training context K; a run's ``eval_mode`` "window" does the same for Decision-RWKV).
    """

    def __init__(self, model: DecisionModel, state_mean, state_std, reward_scale: float, target_return: float,
                 action_low=None, action_high=None, window: int | None = None):
        c = model.config
        self.model = model.eval()
        self.state_mean = _vector("state_mean", state_mean, c.state_dim)
        self.state_std = _vector("state_std", state_std, c.state_dim)
        if not (self.state_std > 0).all():
            raise ValueError("Policy: state_std must be positive")
        self.reward_scale = _finite("reward_scale", reward_scale)
        self.target_return = _finite("target_return", target_return)
        bounds = [None if b is None else torch.as_tensor(_vector(name, b, c.act_dim))
                  for name, b in (("action_low", action_low), ("action_high", action_high))]
        if (bounds[0] is None) != (bounds[1] is None):
            raise ValueError("Policy: give both action_low and action_high, or neither")
        self.action_low, self.action_high = bounds
        # DT attends over the context it was trained with; Decision-RWKV carries its state unless asked.
        self._window = c.context_len if c.kind == "dt" and window is None else window
        self.reset()

    @classmethod
    def load(cls, path, target_return: float | None = None, action_low=None, action_high=None,
             task: int | None = None) -> "Policy":
        """From a run directory of ``python -m drwkv.train`` or ``drwkv.lifelong`` (model.pt + policy.json)
        or a model file in it. ``target_return``: None takes the run's first evaluation target. ``task``: for a
        lifelong run, the valve to act on (its normaliser and target); None = the last task learned."""
        path = Path(path)
        model_path = path / MODEL_FILE if path.is_dir() else path
        policy_path = model_path.parent / POLICY_FILE
        for needed in (model_path, policy_path):
            if not needed.is_file():
                raise FileNotFoundError(f"Policy.load: {needed} not found (a run directory holds {MODEL_FILE} "
                                        f"and {POLICY_FILE}; for a bare model build Policy(model, ...) directly)")
        model = load_model(model_path)  # ValueError for a corrupt or foreign file
        try:
            saved = _for_task(json.loads(policy_path.read_text()), task, policy_path)
            normalizer = saved["normalizer"]
            mean, std, reward_scale = normalizer["mean"], normalizer["std"], saved["reward_scale"]
            if target_return is None:
                target_return = saved["target_returns"][0]
            window = model.config.context_len if saved.get("eval_mode") == "window" else None
        except _NoSuchTask as error:
            raise ValueError(str(error)) from None
        except (ValueError, KeyError, IndexError, TypeError) as error:
            raise ValueError(f"Policy.load: {policy_path} is not a valid policy file "
                             f"({type(error).__name__}: {error})") from error
        return cls(model, mean, std, reward_scale, target_return, action_low, action_high, window)

    @property
    def state_dim(self) -> int:
        return self.model.config.state_dim

    @property
    def act_dim(self) -> int:
        return self.model.config.act_dim

    def reset(self, target_return: float | None = None) -> None:
        """Starts an episode: empty history, timestep 0, return-to-go back at the target."""
        if target_return is not None:
            self.target_return = _finite("target_return", target_return)
        self._state = self.model.initial_state(1, window=self._window)
        self._t = 0
        self._return = 0.0

    def act(self, observation, reward: float = 0.0) -> np.ndarray:
        """The action (act_dim,) float32 for ``observation`` (state_dim,). ``reward``: what the previous
        action earned (ignored on the first call of an episode)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != (self.state_dim,):
            raise ValueError(f"act: observation must have shape ({self.state_dim},), got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("act: observation contains NaN or inf")
        reward = _finite("act: reward", reward)
        earned = self._return + reward if self._t > 0 else 0.0
        # The evaluator's arithmetic, so that a policy and an evaluation act alike to the last bit:
        # return-to-go in float64 then float32, normalisation in float32.
        rtg = np.array([(self.target_return - earned) * self.reward_scale], dtype=np.float32)
        states = ((obs - self.state_mean) / self.state_std).astype(np.float32)[None]
        actions, state = self.model.step(self._state, torch.from_numpy(rtg), torch.from_numpy(states),
                                         torch.tensor([self._t]))
        actions = actions.float()
        if self.action_low is not None:
            actions = torch.maximum(torch.minimum(actions, self.action_high), self.action_low)
        self._state = self.model.push_action(state, actions)
        self._return, self._t = earned, self._t + 1
        return actions[0].numpy()


class _NoSuchTask(Exception):
    pass


def _for_task(saved: dict, task: int | None, path: Path) -> dict:
    """A lifelong policy file's entry for ``task`` over its top-level (last task's) settings."""
    if task is None:
        return saved
    entries = {entry["task"]: entry for entry in saved.get("tasks", [])}
    if task not in entries:
        raise _NoSuchTask(f"Policy.load: {path} has no task {task!r} "
                          f"(its tasks: {sorted(entries) if entries else 'none: not a lifelong run'})")
    return {**saved, **entries[task]}


def _vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.shape != (size,):
        raise ValueError(f"Policy: {name} must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"Policy: {name} contains NaN or inf")
    return array


def _finite(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    return number
