"""drwkv_envs: D'Claw valve-turning environments (ten valves) on the ``mujoco`` bindings.

Importing this package is cheap (no mujoco); ``drwkv_envs.dclaw`` holds the environment.
"""
from drwkv_envs.registration import ALL_IDS, env_id, register_envs

__all__ = ["ALL_IDS", "env_id", "register_envs"]
