"""Typed settings of the behaviour-policy commands: one training run, one level selection.

The command line (``python -m drwkv.experts``) builds these from its flags; Python callers build them
directly. Every default that depends on another setting is resolved in ``__post_init__``, and every bad
value is a ``ValueError`` naming its flag.
"""
from __future__ import annotations

import shlex
from dataclasses import dataclass, fields
from pathlib import Path

from drwkv.datasets.reference_scores import reference_scores
from drwkv.flags import flag as _flag
from drwkv.flags import format_value
from drwkv.datasets.registry import POLICY_DIR, gym_id
from drwkv.experts.checkpoints import COMMITTED_RUNS_DIR
from drwkv.experts.sb3 import ALGORITHMS

# --dense-snapshot-every applies while the latest snapshot's sampled return lies in this range, as fractions
# of the D4RL expert return: around `levels`' medium (0.25-0.45 of the expert, which lands near that
# reference when the expert reaches the >= 90 target).
DENSE_SNAPSHOT_WINDOW = (0.15, 0.5)
DEFAULT_TARGET_SUCCESS = 0.9  # with --stop-success: what the final evaluation must confirm
LEVEL_CANDIDATES = 3  # snapshots evaluated in full per level, chosen by their quick returns


def _command_line(config, command: str, positional: str) -> str:
    """The command that reproduces ``config``: its positional argument and every setting off its default."""
    words = [command, getattr(config, positional)]
    for spec in fields(config):
        value = getattr(config, spec.name)
        if spec.name in (positional, "command") or value == spec.default:
            continue
        if isinstance(value, bool):
            words += [_flag(spec.name) if value else "--no-" + _flag(spec.name)[2:]]
        else:
            words += [_flag(spec.name), format_value(value)]
    return "python -m drwkv.experts " + shlex.join(words)


def _at_least(config, minimum: int, *names: str) -> None:
    for name in names:
        if getattr(config, name) < minimum:
            raise ValueError(f"{_flag(name)} must be >= {minimum}, got {getattr(config, name)}")


@dataclass
class ExpertTrainConfig:
    """One SAC or TQC run (``experts train``); a rerun with the same name and seed resumes it."""

    env: str  # an env key (dclaw-T0 ... dclaw-T9, hopper, halfcheetah, walker2d) or a gymnasium id
    name: str | None = None  # policy name; default: the env key, e.g. dclaw-T0
    steps: int = 100_000  # total environment steps (the resume target)
    seed: int = 0  # SB3's seed; part of the run folder's name
    workdir: str | None = None  # checkpoint folder; default: $DRWKV_CACHE/experts/<name>-seed<seed>
    cache_dir: str | None = None  # cache root; default: $DRWKV_CACHE or ~/.cache/drwkv
    # Policy folder: the actor goes into its actors/<family>.npz, the report into <name>.json.
    out_dir: str = str(POLICY_DIR)
    checkpoint_every: int = 10_000  # steps between checkpoints
    eval_episodes: int = 50  # episodes of the final seeded evaluation
    # Steps between quick evaluations for early stopping (0: off; only with --stop-success / --stop-return).
    eval_every: int = 10_000
    quick_eval_episodes: int = 10  # episodes of each quick evaluation
    min_steps: int = 0  # no early stop before this many steps
    stop_success: float | None = None  # stop when the quick evaluation's success reaches this
    stop_return: float | None = None  # stop when the quick evaluation's mean sampled-action return reaches this
    # With --stop-success: the final evaluation must reach this, else training goes on (None: 0.9).
    target_success: float | None = None
    snapshot_every: int = 0  # steps between actors saved along the run (medium-replay)
    # Also snapshot this often while the latest snapshot's sampled return is 0.15-0.5 of the env's D4RL
    # expert return (DENSE_SNAPSHOT_WINDOW), around where `levels` picks medium (D4RL envs only).
    dense_snapshot_every: int = 0
    export_snapshots: bool = False  # commit-ready copies of the snapshots
    # At every checkpoint, also write a weights-only copy (no replay buffer) to <runs-dir>/<name>-seed<seed>,
    # to commit while the run is unfinished: a fresh machine resumes from it; the run deletes it when it ends.
    commit_checkpoints: bool = False
    # Committed weights-only checkpoints of unfinished runs (default: the checkout's expert_runs/).
    runs_dir: str = str(COMMITTED_RUNS_DIR)
    # Start from another run's networks (e.g. dclaw-T0: the valves differ only in shape); fresh replay
    # buffer and step count.
    init_from: str | None = None
    algo: str = "sac"  # sac (stable-baselines3) or tqc (sb3-contrib); a resumed run keeps its own
    learning_rate: float = 3e-4  # Adam's learning rate
    # Replay capacity (None: --steps, i.e. keep everything; SB3 preallocates it and the checkpoint pickles
    # all of it).
    buffer_size: int | None = None
    learning_starts: int = 1_000  # random-action steps before updates
    batch_size: int = 256  # transitions per update
    gamma: float = 0.99  # discount
    train_freq: int = 1  # environment steps between updates
    gradient_steps: int = 1  # updates each time
    net: tuple[int, ...] = (256, 256)  # hidden layer sizes
    threads: int = 1  # torch threads (the machine is shared)
    command: str | None = None  # the command line recorded with the run; default: one built from the settings

    def __post_init__(self) -> None:
        gym_id(self.env)  # an unknown env is a ValueError naming the known ones
        if self.algo not in ALGORITHMS:
            raise ValueError(f"--algo must be one of {', '.join(ALGORITHMS)}, got {self.algo!r}")
        self.net = tuple(int(n) for n in self.net)
        _at_least(self, 1, "steps", "checkpoint_every", "eval_episodes", "quick_eval_episodes", "batch_size",
                  "train_freq", "gradient_steps", "threads", *(["buffer_size"] if self.buffer_size else []))
        _at_least(self, 0, "eval_every", "min_steps", "snapshot_every", "learning_starts")
        if not self.net or min(self.net) < 1:
            raise ValueError(f"--net takes positive layer sizes, got {list(self.net)}")
        if self.dense_snapshot_every:
            if reference_scores(self.env)[1] is None:
                raise ValueError(f"--dense-snapshot-every: {self.env} has no D4RL expert return to place its "
                                 "window; use --snapshot-every alone")
            if self.dense_snapshot_every < 0 or (self.snapshot_every and
                                                 self.snapshot_every % self.dense_snapshot_every):
                raise ValueError("--dense-snapshot-every must be positive and divide --snapshot-every, got "
                                 f"{self.dense_snapshot_every} and {self.snapshot_every}")
        if self.command is None:
            self.command = _command_line(self, "train", "env")
        self.name = self.name or self.env
        self.buffer_size = self.buffer_size or self.steps
        if self.stop_success is not None and self.target_success is None:
            self.target_success = DEFAULT_TARGET_SUCCESS

    @property
    def stop_check_every(self) -> int:
        """Steps between quick evaluations: none without a stop criterion (they could stop nothing)."""
        return self.eval_every if self.stop_success is not None or self.stop_return is not None else 0

    @property
    def hyperparameters(self) -> dict:
        return {"seed": self.seed, "learning_rate": self.learning_rate, "buffer_size": self.buffer_size,
                "learning_starts": self.learning_starts, "batch_size": self.batch_size, "gamma": self.gamma,
                "train_freq": self.train_freq, "gradient_steps": self.gradient_steps, "net_arch": list(self.net)}


@dataclass
class LevelsConfig:
    """Expert, medium and medium-replay policies out of one run's snapshots (``experts levels``)."""

    env: str  # hopper, halfcheetah or walker2d (or any env key)
    run: str  # the run's --name (its snapshots are in its work folder)
    seed: int = 0  # the run's --seed
    workdir: str | None = None  # the run's folder; default: in the cache, else the committed copy
    cache_dir: str | None = None  # cache root; default: $DRWKV_CACHE or ~/.cache/drwkv
    # Committed weights-only checkpoints of unfinished runs (default: the checkout's expert_runs/).
    runs_dir: str = str(COMMITTED_RUNS_DIR)
    out_dir: str = str(POLICY_DIR)  # policy folder: actors/<env>.npz and the JSON reports
    eval_episodes: int = 50  # seeded episodes per full evaluation
    # Take the medium (and medium-replay) from this second run of the env, as D4RL did, e.g. when --run's
    # return jumps past the medium band between snapshots.
    medium_run: str | None = None
    medium_seed: int | None = None  # the medium run's --seed (None: --seed)
    medium_workdir: str | None = None  # the medium run's folder; default from --medium-run and --medium-seed
    candidates: int = LEVEL_CANDIDATES  # snapshots evaluated in full per level (picked by their quick returns)
    command: str | None = None  # the command line recorded with the levels; default: one built from the settings

    def __post_init__(self) -> None:
        gym_id(self.env)
        _at_least(self, 1, "eval_episodes", "candidates")
        if self.command is None:
            self.command = _command_line(self, "levels", "env")
        if self.medium_seed is None:
            self.medium_seed = self.seed

    @property
    def out_path(self) -> Path:
        return Path(self.out_dir)
