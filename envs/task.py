"""The turn-valve task: angle error, reward terms and success (ROBEL's DClawTurn, docs/environments.md).

reward = -5 |err| - ||q - q_reset|| - ||qvel entries with |v| >= 0.5|| + 10 [|err| < 0.25] + 50 [|err| < 0.1]
"""
from __future__ import annotations

import math

import numpy as np

SUCCESS_THRESHOLD = 0.1  # rad: success is |err| < 0.1 (at the end of the episode)
SMALL_BONUS_THRESHOLD = 0.25
FAST_JOINT_SPEED = 0.5  # rad/s: only joint speeds at least this large are penalised

# Names of the reward terms, in the order they are summed; `info` carries each under its name.
REWARD_TERMS = ("target_dist_cost", "pose_diff_cost", "joint_vel_cost", "bonus_small", "bonus_big")


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def angle_error(target: float, angle: float) -> float:
    """Signed error from the valve ``angle`` to the ``target``, wrapped into [-pi, pi)."""
    return wrap_angle(target - angle)


def reward_terms(finger_qpos: np.ndarray, finger_qvel: np.ndarray, reset_pose: np.ndarray,
                 error: float) -> dict[str, float]:
    """The five reward terms for one state; their sum is the step's reward."""
    dist = abs(error)
    fast = finger_qvel[np.abs(finger_qvel) >= FAST_JOINT_SPEED]
    return {
        "target_dist_cost": -5.0 * dist,
        "pose_diff_cost": -float(np.linalg.norm(finger_qpos - reset_pose)),
        "joint_vel_cost": -float(np.linalg.norm(fast)),
        "bonus_small": 10.0 if dist < SMALL_BONUS_THRESHOLD else 0.0,
        "bonus_big": 50.0 if dist < SUCCESS_THRESHOLD else 0.0,
    }


def is_success(error: float) -> bool:
    return abs(error) < SUCCESS_THRESHOLD
