"""Offline datasets: one in-memory trajectory format, D4RL / Minari readers, D4RL writer, builders.

    from drwkv.datasets import read_d4rl, read_minari, write_d4rl, TrajectoryDataset
"""
from drwkv.datasets.d4rl import read_d4rl, write_d4rl
from drwkv.datasets.minari import read_minari
from drwkv.datasets.reference_scores import D4RL_REFERENCE_SCORES, reference_scores
from drwkv.datasets.trajectories import DatasetMetadata, Episode, TrajectoryDataset, concatenate
from drwkv.datasets.validation import DatasetError

__all__ = [
    "D4RL_REFERENCE_SCORES",
    "DatasetError",
    "DatasetMetadata",
    "Episode",
    "TrajectoryDataset",
    "concatenate",
    "read_d4rl",
    "read_minari",
    "reference_scores",
    "write_d4rl",
]
