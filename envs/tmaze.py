"""TMazeEnv: a long corridor, a cue shown only at the first step, and a turn at its end that must match the cue.

The standard memory test (the passive T-maze of the memory-RL literature, e.g. RATE, ICLR 2026) with a
continuous action space, so the decision models of drwkv act in it as they do in D'Claw.

- corridor: ``length`` (L, an int >= 2) cells, 0 .. L-1; the agent starts in cell 0 and the junction is
  cell L-1.
- observation (3, float32): the cue (+1 or -1 at t = 0, 0 at every later step), the position as the
  fraction of the corridor walked (cell / (L-1), 0 .. 1) and the junction flag (1 in cell L-1, else 0).
- action (2, float32) in [-1, 1]: ``action[0] > 0`` moves one cell forward, anything else stays put
  (the corridor has no way back); in the junction cell, the sign of ``action[1]`` turns: up if > 0, down
  otherwise, and the episode terminates. Cue +1 means up is the correct turn, cue -1 means down.
- reward: ``-step_cost`` every step, plus 1 on the step that turns to the cued side (0 for the other
  side). The default step cost, 0.1 / L, makes walking the corridor at full speed cost 0.1 whatever its
  length, so returns are about 0.9 (right turn) and -0.1 (wrong turn) at every L.
- success: ``info["success"]`` is True once the agent has turned to the cued side (False before the
  turn, after a wrong turn and on truncation), as the D'Claw environments report it.
- time limit: an agent at full speed turns on step L; the registered id ``drwkv/TMaze-v0`` truncates at
  ``time_limit(L)`` = 2 L steps by a ``TimeLimit`` (``make_tmaze`` adds it, because the limit depends on
  L); a ``TMazeEnv`` made directly runs until it turns.
- seeding: ``reset(seed=...)`` draws the cue from the environment's generator, so a seed fixes the cue;
  ``reset(options={"cue": 1 | -1})`` sets it. The dynamics are deterministic.

Version History
- v0: first version.
"""
from __future__ import annotations

import numbers

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from drwkv_envs.actions import checked_action

OBS_DIM, ACT_DIM = 3, 2
DEFAULT_LENGTH = 100
FULL_CORRIDOR_COST = 0.1  # the default step cost is this / L


def check_length(length) -> int:
    """``length`` as an int, or a one-line ValueError: it must be an integer >= 2 (bools are not lengths)."""
    if isinstance(length, bool) or not isinstance(length, numbers.Integral):
        raise ValueError(f"TMazeEnv: length must be an integer >= 2, got {length!r} ({type(length).__name__})")
    if length < 2:
        raise ValueError(f"TMazeEnv: length must be an integer >= 2, got {length}")
    return int(length)


def time_limit(length: int) -> int:
    """Steps before ``drwkv/TMaze-v0`` truncates: twice the L steps of a walk at full speed."""
    return 2 * check_length(length)


def default_step_cost(length: int) -> float:
    return FULL_CORRIDOR_COST / check_length(length)


class TMazeEnv(gym.Env):
    """A T-maze of ``length`` cells; ``step_cost`` per step (None: 0.1 / length)."""

    metadata = {"render_modes": []}

    def __init__(self, length: int = DEFAULT_LENGTH, step_cost: float | None = None):
        self.length = check_length(length)
        if step_cost is None:
            step_cost = default_step_cost(self.length)
        if (isinstance(step_cost, bool) or not isinstance(step_cost, numbers.Real)
                or not 0.0 <= float(step_cost) < 1.0):
            raise ValueError(f"TMazeEnv: step_cost must be a number in [0, 1), got {step_cost!r}")
        self.step_cost = float(step_cost)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)
        self.observation_space = spaces.Box(np.array([-1.0, 0.0, 0.0], np.float32),
                                            np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32)
        self.cue = 1
        self.position = 0
        self.steps = 0
        self.turned: str | None = None

    # ----------------------------------------------------------------------------------------------
    @property
    def at_junction(self) -> bool:
        return self.position == self.length - 1

    def _observation(self) -> np.ndarray:
        cue = float(self.cue) if self.steps == 0 else 0.0
        return np.array([cue, self.position / (self.length - 1), float(self.at_junction)], dtype=np.float32)

    def _info(self) -> dict:
        correct = self.turned == ("up" if self.cue > 0 else "down")
        return {"success": correct, "is_success": correct, "cue": self.cue, "position": self.position,
                "turned": self.turned}

    # ----------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start in cell 0 with a new cue (drawn, or ``options["cue"]``)."""
        super().reset(seed=seed)
        cue = 1 if self.np_random.random() < 0.5 else -1  # drawn even when fixed: seeds stay aligned
        if options:
            unknown = set(options) - {"cue"}
            if unknown:
                raise ValueError(f"TMazeEnv.reset: unknown options {sorted(unknown)}")
            if options["cue"] not in (1, -1) or isinstance(options["cue"], bool):
                raise ValueError(f"TMazeEnv.reset: cue must be 1 or -1, got {options['cue']!r}")
            cue = int(options["cue"])
        self.cue, self.position, self.steps, self.turned = cue, 0, 0, None
        return self._observation(), self._info()

    def step(self, action):
        if self.turned is not None:
            raise RuntimeError("TMazeEnv.step: the episode has ended (the agent turned); call reset()")
        a = checked_action(action, ACT_DIM, "TMazeEnv")
        reward = -self.step_cost
        terminated = False
        if self.at_junction:
            self.turned = "up" if a[1] > 0 else "down"
            terminated = True
            if (self.turned == "up") == (self.cue > 0):
                reward += 1.0
        elif a[0] > 0:
            self.position += 1
        self.steps += 1
        return self._observation(), float(reward), terminated, False, self._info()


def make_tmaze(length: int = DEFAULT_LENGTH, step_cost: float | None = None) -> gym.Env:
    """The registered id's entry point: a ``TMazeEnv`` in a ``TimeLimit`` of ``time_limit(length)`` steps."""
    return TimeLimit(TMazeEnv(length, step_cost), max_episode_steps=time_limit(length))
