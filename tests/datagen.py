"""Small synthetic datasets that the tests make themselves (no downloads, no experts needed)."""
from __future__ import annotations

import numpy as np

from drwkv.datasets import DatasetMetadata, TrajectoryDataset

ENV_ID = "drwkv/DClawTurnFixed-T0-v1"


def synthetic_dataset(episodes=6, length=40, obs_dim=21, act_dim=9, seed=0, env_id=ENV_ID) -> TrajectoryDataset:
    """Random but well-formed trajectories; the actions depend on the states so there is something to fit."""
    rng = np.random.default_rng(seed)
    n = episodes * length
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    actions = np.tanh(obs[:, :act_dim] * 0.5).astype(np.float32)
    rewards = rng.normal(size=n).astype(np.float32)
    timeouts = np.zeros(n, bool)
    timeouts[length - 1 :: length] = True
    return TrajectoryDataset(obs, actions, rewards, np.zeros(n, bool), timeouts,
                             DatasetMetadata(name="synthetic-dclaw", env_id=env_id, source="test"))
