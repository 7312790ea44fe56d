"""Gymnasium ids of the D'Claw valve-turning tasks, registered without importing mujoco.

``drwkv/DClawTurnFixed-T{i}-v1``: valve i, start 0, target pi.
``drwkv/DClawTurnRandom-T{i}-v1``: valve i, start in +-pi/3, target pi +- pi/3.
``drwkv/TMaze-v0``: the T-maze memory task (``drwkv_envs.tmaze``; ``length=L``, time limit 2 L).
"""
from __future__ import annotations

import gymnasium

NUM_VALVES = 10  # kept in step with drwkv_envs.valves.NUM_VALVES (checked by the tests)
EPISODE_STEPS = 40
ENTRY_POINT = "drwkv_envs.dclaw:DClawTurnEnv"
TMAZE_ID = "drwkv/TMaze-v0"
# A factory, not the class: it wraps the TimeLimit itself, because the limit depends on the length L.
TMAZE_ENTRY_POINT = "drwkv_envs.tmaze:make_tmaze"


def env_id(valve: int, randomize: bool = False) -> str:
    return f"drwkv/DClawTurn{'Random' if randomize else 'Fixed'}-T{valve}-v1"


ALL_IDS = tuple(env_id(v, r) for r in (False, True) for v in range(NUM_VALVES))


def register_envs() -> None:
    """Register the 20 D'Claw ids and the T-maze (idempotent: ids already registered are left alone)."""
    if TMAZE_ID not in gymnasium.registry:
        gymnasium.register(id=TMAZE_ID, entry_point=TMAZE_ENTRY_POINT, max_episode_steps=None)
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
