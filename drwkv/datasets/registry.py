"""Short names for the environments we build data for, and where their committed policies live.

``dclaw-T0`` .. ``dclaw-T9`` are the D'Claw valves (``drwkv/DClawTurnFixed-T{k}-v1``, registered on
``import drwkv``); ``hopper``, ``halfcheetah`` and ``walker2d`` are gymnasium's v5 locomotion tasks.
Policies are committed as package data in ``drwkv/expert_policies/``: ``<policy name>.json`` (the measured
numbers and the training command) and the actor in ``actors/<family>.npz`` (``drwkv.datasets.policy_store``).
"""
from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym

LOCOMOTION_IDS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}
DCLAW_VALVES = tuple(range(10))
DCLAW_KEY = re.compile(r"^dclaw-T(\d)$")
POLICY_DIR = Path(__file__).resolve().parent.parent / "expert_policies"


def env_keys() -> list[str]:
    return [f"dclaw-T{k}" for k in DCLAW_VALVES] + list(LOCOMOTION_IDS)


def gym_id(key: str) -> str:
    """'dclaw-T3' -> 'drwkv/DClawTurnFixed-T3-v1', 'hopper' -> 'Hopper-v5'; gymnasium ids pass through."""
    if match := DCLAW_KEY.match(key):
        return f"drwkv/DClawTurnFixed-T{match.group(1)}-v1"
    if key in LOCOMOTION_IDS:
        return LOCOMOTION_IDS[key]
    if key in gym.registry:
        return key
    raise ValueError(f"unknown environment {key!r}; known: {', '.join(env_keys())} or any gymnasium id")


def make_env(key: str, **kwargs) -> gym.Env:
    # The D'Claw ids are registered by `import drwkv`, which importing this module has already done.
    env_id = gym_id(key)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as error:
        raise RuntimeError(f"cannot create environment {env_id!r} for {key!r}: {error}") from error

