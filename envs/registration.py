"""Gymnasium ids of the D'Claw valve-turning tasks, registered without importing mujoco.

``drwkv/DClawTurnFixed-T{i}-v1``: valve i, start 0, target pi.
``drwkv/DClawTurnRandom-T{i}-v1``: valve i, start in +-pi/3, target pi +- pi/3.
"""
from __future__ import annotations

import gymnasium

NUM_VALVES = 10  # kept in step with drwkv_envs.valves.NUM_VALVES (checked by the tests)
EPISODE_STEPS = 40
ENTRY_POINT = "drwkv_envs.dclaw:DClawTurnEnv"


def env_id(valve: int, randomize: bool = False) -> str:
    return f"drwkv/DClawTurn{'Random' if randomize else 'Fixed'}-T{valve}-v1"


ALL_IDS = tuple(env_id(v, r) for r in (False, True) for v in range(NUM_VALVES))


def register_envs() -> None:
    """Register the 20 ids (idempotent: ids already registered are left alone)."""
    for randomize in (False, True):
        for valve in range(NUM_VALVES):
            name = env_id(valve, randomize)
            if name in gymnasium.registry:
                continue
            gymnasium.register(
                id=name,
                entry_point=ENTRY_POINT,
                max_episode_steps=EPISODE_STEPS,
                kwargs={"valve": valve, "randomize": randomize},
            )
