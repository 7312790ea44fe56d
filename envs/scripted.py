"""Scripted finger motions for the turn-valve task: a ratcheting gait, open loop or closed on the error.

The gait repeats eight control steps, the same for all three fingers (the claw is symmetric):
reach out and up on one side, come down beside or onto the valve, sweep the abduction joint across
(this pushes the valve round), lift out again and swing back. Sweeping with positive abduction turns the
valve towards positive angles. ``ScriptedTurner`` chooses each cycle's sweep direction and size from the
observed angle error and lets go of the valve (returns to the reset pose) once the error is small.
"""
from __future__ import annotations

import numpy as np

from drwkv_envs.mjcf import JOINT_RANGES, RESET_POSE

_LOW = np.array([r[0] for r in JOINT_RANGES])
_HIGH = np.array([r[1] for r in JOINT_RANGES])

# (abduction side in {-1, 0, 1}, joint 1, joint 2) per control step. Joint 1 + joint 2 = 0 keeps the
# distal link vertical; joint 1 < 0 moves the fingertip outward and up, > 0 inward and down.
GAIT = (
    (-1, -0.9, 0.9),
    (-1, -0.3, 0.3),
    (-1, 0.2, -0.2),
    (0, 0.2, -0.2),
    (1, 0.2, -0.2),
    (1, -0.3, 0.3),
    (1, -0.9, 0.9),
    (0, -0.9, 0.9),
)
MAX_SWEEP = 0.45  # rad of abduction either side, inside the joint range of +-0.48
_SWEEPING = (3, 4)  # the gait steps that push the valve round


def joint_action(finger_pose) -> np.ndarray:
    """The normalised 9-action that commands every finger to ``finger_pose`` (3 joint angles, rad)."""
    pose = np.asarray(finger_pose, dtype=np.float64)
    normalised = (pose - (_LOW + _HIGH) / 2) / ((_HIGH - _LOW) / 2)
    return np.tile(np.clip(normalised, -1.0, 1.0), 3).astype(np.float32)


def gait_action(step: int, sweep: float = MAX_SWEEP) -> np.ndarray:
    """Open-loop gait: the action at control step ``step``; ``sweep`` > 0 turns the valve positively."""
    side, q1, q2 = GAIT[step % len(GAIT)]
    return joint_action((side * sweep, q1, q2))


class ScriptedTurner:
    """A closed-loop scripted policy: ratchet towards the target, let go when within ``tolerance``.

    Call ``reset()`` at the start of each episode, then ``policy(obs)`` for each step's action.
    ``gain`` scales a cycle's sweep (rad of abduction per rad of error), clipped to
    [``min_sweep``, ``MAX_SWEEP``]. A simple baseline, not an expert: on v1 it ends about a third of the
    random-task episodes within 0.1 rad (36 of 100, seeds 1000..1009 per valve: T7 9/10, T0 and T1 8/10,
    T5, T6 and T8 0/10; ``bench/scripted_turner.py``). From the fixed start the open-loop gait barely
    moves T5 and T8, as in the ten-valve benchmark (docs/environments.md).
    """

    def __init__(self, gain: float = 0.3, min_sweep: float = 0.1, tolerance: float = 0.08):
        self.gain, self.min_sweep, self.tolerance = gain, min_sweep, tolerance
        self.reset()

    def reset(self) -> None:
        self._phase = 0
        self._sweep = 0.0

    def __call__(self, obs) -> np.ndarray:
        error = float(obs[20])
        if abs(error) < self.tolerance:
            if GAIT[self._phase][1] <= -0.9:  # fingers are out of the valve's way: let go
                self._phase = 0
                return joint_action(RESET_POSE)
            if self._phase in _SWEEPING:  # close enough mid-sweep: stop pushing, lift out
                self._phase = _SWEEPING[-1] + 1
        if self._phase == 0:
            self._sweep = float(np.sign(error) * np.clip(self.gain * abs(error), self.min_sweep, MAX_SWEEP))
        action = gait_action(self._phase, self._sweep)
        self._phase = (self._phase + 1) % len(GAIT)
        return action
