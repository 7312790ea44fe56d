"""Behaviour policies for the datasets: SAC (stable-baselines3) or TQC (sb3-contrib) experts, trained,
resumed, evaluated and exported as numpy actors.

- ``config``: ``ExpertTrainConfig`` (one run) and ``LevelsConfig`` (one level selection);
- ``run``: ``train_expert``; ``callbacks``: its SB3 callbacks; ``checkpoints``: saves, the weights-only
  copy to commit, the run lock;
- ``levels``: ``select_levels``, D4RL's expert / medium / medium-replay out of a run's snapshots;
- ``status``: every run's state and ETA, learning curves, the committed policies' table;
- ``evaluation``: ``evaluate_actor``; ``sb3``: SB3 glue; ``cli``: ``python -m drwkv.experts``.
"""
from drwkv.experts.checkpoints import committed_run_dir, export_weights_only, run_is_training, run_lock
from drwkv.experts.cli import main
from drwkv.experts.config import ExpertTrainConfig, LevelsConfig
from drwkv.experts.evaluation import EVAL_SEED, evaluate_actor
from drwkv.experts.levels import select_levels
from drwkv.experts.run import train_expert
from drwkv.experts.sb3 import actor_from_sb3
from drwkv.experts.status import expert_runs_status, levels_by_run, plot_learning_curves

__all__ = [
    "EVAL_SEED",
    "ExpertTrainConfig",
    "LevelsConfig",
    "actor_from_sb3",
    "committed_run_dir",
    "evaluate_actor",
    "expert_runs_status",
    "export_weights_only",
    "levels_by_run",
    "main",
    "plot_learning_curves",
    "run_is_training",
    "run_lock",
    "select_levels",
    "train_expert",
]
