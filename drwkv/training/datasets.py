"""Finds the dataset a run names: a local D4RL file or Minari folder, or a named dataset built into the cache."""
from __future__ import annotations

import re
from pathlib import Path

from drwkv.datasets import TrajectoryDataset, read_d4rl, read_minari
from drwkv.datasets.builders import LOCOMOTION_LEVELS
from drwkv.datasets.catalog import dclaw_dataset, locomotion_dataset
from drwkv.datasets.registry import LOCOMOTION_IDS
from drwkv.datasets.tmaze import parse_name as tmaze_length, tmaze_dataset

DCLAW_NAME = re.compile(r"^dclaw-T(\d)-expert$")


def dataset_names() -> list[str]:
    return [f"dclaw-T{k}-expert" for k in range(10)] + [
        f"{env}-{level}" for env in LOCOMOTION_IDS for level in LOCOMOTION_LEVELS
    ] + ["tmaze-L<L> (L >= 2)"]


def is_dataset_name(name: str) -> bool:
    """A name ``open_dataset`` builds: one of ``dataset_names()`` or ``tmaze-L{L}`` for any L."""
    return name in dataset_names() or tmaze_length(name) is not None


def open_dataset(name: str, cache_dir: str | None = None, episodes: int = 300,
                 env_id: str | None = None, progress: bool = True,
                 steps: int | None = None) -> TrajectoryDataset:
    """``name`` is a path (``.hdf5``/``.h5`` file in D4RL layout, or a Minari dataset folder) or a dataset
    name such as ``dclaw-T0-expert`` (``episodes`` episodes) or ``hopper-medium``, loaded from the cache or
    built there from the committed policies. ``env_id`` names the environment of a file or folder that
    names none (or overrides the one it names); ``progress`` shows the build's progress bar; ``steps`` is
    the number of transitions of a built locomotion dataset (default: D4RL's size)."""
    path = Path(name).expanduser()
    if path.is_file():
        return read_d4rl(path, env_id=env_id)
    if path.is_dir():
        return read_minari(path, env_id=env_id)
    if env_id is not None:
        raise ValueError(f"--env-id applies to dataset files and folders; {name!r} is a named dataset "
                         "whose environment is known")
    if match := DCLAW_NAME.match(name):
        return dclaw_dataset(int(match.group(1)), episodes=episodes, cache=cache_dir, progress=progress)
    if (length := tmaze_length(name)) is not None:
        return tmaze_dataset(length, cache=cache_dir, progress=progress)
    for env in LOCOMOTION_IDS:
        for level in LOCOMOTION_LEVELS:
            if name == f"{env}-{level}":
                return locomotion_dataset(env, level, steps=steps, cache=cache_dir, progress=progress)
    raise ValueError(
        f"unknown dataset {name!r}: not a file or folder, and not one of {', '.join(dataset_names())}"
    )
