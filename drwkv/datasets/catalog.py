"""The catalog of named datasets, each loaded from the cache or built into it: ``dclaw_dataset``
(``dclaw-T<k>-expert``), ``locomotion_dataset`` (``<env>-medium``, ``-medium-replay``, ``-medium-expert``).

Builds are deterministic: same policy file + same seed + same size = the same arrays. Cached files are
keyed by all three (the policy by a hash of its weights), so changing an expert rebuilds its data. The
cache folder is ``cache`` > ``$DRWKV_CACHE`` > ``~/.cache/drwkv`` (``drwkv.datasets.cache``).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from drwkv.datasets.builders import build_dclaw, build_locomotion, load_policy, medium_replay_snapshots
from drwkv.datasets.cache import cache_dir, cached_build
from drwkv.datasets.trajectories import TrajectoryDataset

# Part of every cached file name: bump a kind's version when its builder's output (arrays or metadata)
# changes, so caches rebuild only what changed. medium-replay 4: cumulative quotas per actor.
BUILD_VERSIONS = {"dclaw": 3, "medium": 3, "medium-expert": 3, "medium-replay": 4}
DEFAULT_DCLAW_EPISODES = 100
PAPER_DCLAW_EPISODES = 10_000
# D4RL v2's sizes, the default: medium 1M transitions, medium-expert 2M, and medium-replay the number of
# transitions D4RL's medium-replay files hold (its medium run's replay buffer up to medium level).
D4RL_LOCOMOTION_STEPS = {"medium": 1_000_000, "medium-expert": 2_000_000}
D4RL_MEDIUM_REPLAY_STEPS = {"hopper": 402_000, "halfcheetah": 202_000, "walker2d": 302_000}


def dclaw_dataset_path(valve: int, episodes: int, seed: int, cache: Path, policy_dir: Path | None = None) -> Path:
    fingerprint = load_policy(f"dclaw-T{valve}", policy_dir, f"the dclaw-T{valve}-expert dataset").fingerprint
    name = f"dclaw-T{valve}-expert-{episodes}ep-seed{seed}-{fingerprint[:12]}-b{BUILD_VERSIONS['dclaw']}.hdf5"
    return cache / "datasets" / name


def dclaw_dataset(valve: int, episodes: int = DEFAULT_DCLAW_EPISODES, seed: int = 0,
                  cache: str | Path | None = None, policy_dir: Path | None = None, force: bool = False,
                  progress: bool = False, batch: int = 16) -> TrajectoryDataset:
    """The ``dclaw-T{valve}-expert`` dataset: loaded from the cache, or built from the committed expert."""
    path = dclaw_dataset_path(valve, episodes, seed, cache_dir(cache), policy_dir)
    return cached_build(path, lambda: build_dclaw(valve, episodes, seed, policy_dir, batch=batch, progress=progress),
                   force, progress)


def locomotion_steps(env: str, level: str) -> int:
    """D4RL v2's number of transitions for ``{env}-{level}``: the size built unless a smaller one is asked."""
    if level == "medium-replay":
        return D4RL_MEDIUM_REPLAY_STEPS[env]
    return D4RL_LOCOMOTION_STEPS[level]


def locomotion_dataset(env: str, level: str, steps: int | None = None, seed: int = 0,
                       cache: str | Path | None = None, policy_dir: Path | None = None, force: bool = False,
                       progress: bool = False, batch: int = 16) -> TrajectoryDataset:
    """The ``{env}-{level}`` dataset: loaded from the cache, or built from the committed policies.

    ``steps`` (at least that many transitions, whole episodes) defaults to D4RL's size for the dataset."""
    if steps is not None and steps < 1:
        raise ValueError(f"locomotion_dataset: steps must be >= 1, got {steps}")
    steps = steps or locomotion_steps(env, level)
    names = {"medium": [f"{env}-medium"], "medium-expert": [f"{env}-medium", f"{env}-expert"],
             "medium-replay": None}[level]
    names = names or medium_replay_snapshots(env, policy_dir)
    # Every policy the build uses goes into the key (medium-replay uses many snapshots).
    fingerprint = hashlib.sha256("".join(load_policy(n, policy_dir, f"{env}-{level}").fingerprint
                                         for n in names).encode()).hexdigest()[:12]
    name = f"{env}-{level}-{steps}steps-seed{seed}-{fingerprint}-b{BUILD_VERSIONS[level]}.hdf5"
    path = cache_dir(cache) / "datasets" / name
    return cached_build(path, lambda: build_locomotion(env, level, steps, seed, policy_dir, batch=batch,
                                                  progress=progress), force, progress)
