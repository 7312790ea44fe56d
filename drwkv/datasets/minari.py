"""Minari dataset folders, read from a local path without the minari package.

A dataset folder holds ``data/metadata.json`` and ``data/main_data.hdf5``; the HDF5 file has one group
``episode_{i}`` per episode with ``observations`` (T+1 rows: the final observation is included),
``actions``, ``rewards``, ``terminations`` and ``truncations`` (T rows each).
"""
from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import h5py
import numpy as np

from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.trajectories import DatasetMetadata, TrajectoryDataset
from drwkv.datasets.validation import DatasetError, as_flags, as_float32, check_arrays

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
EPISODE_GROUP = re.compile(r"^episode_(\d+)$")


def _data_dir(path: Path) -> Path:
    """Accepts the dataset folder itself or its ``data`` subfolder."""
    if (path / "data" / "main_data.hdf5").is_file() or (path / "data" / "metadata.json").is_file():
        return path / "data"
    return path


def _env_id(metadata: dict) -> str | None:
    spec = metadata.get("env_spec")
    if isinstance(spec, str):
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError:
            return None
    if isinstance(spec, dict) and isinstance(spec.get("id"), str):
        return spec["id"]
    return None


def read_minari(path: str | os.PathLike, name: str | None = None) -> TrajectoryDataset:
    """Reads a local Minari dataset folder into a validated ``TrajectoryDataset``.

    Episode boundaries are explicit in Minari, so every episode is complete. An episode whose last step
    is neither terminated nor truncated is counted (``metadata.extra['unflagged_episode_ends']``),
    reported with a warning, and marked as a timeout at its last step so the boundary survives.
    """
    path = Path(path)
    data_dir = _data_dir(path)
    metadata_path, hdf5_path = data_dir / "metadata.json", data_dir / "main_data.hdf5"
    context = f"Minari dataset {str(path)!r}"
    if not path.is_dir():
        raise DatasetError(f"{context}: no such folder")
    for required in (metadata_path, hdf5_path):
        if not required.is_file():
            raise DatasetError(f"{context}: missing {required} (a Minari folder has data/metadata.json "
                               "and data/main_data.hdf5)")
    try:
        metadata = json.loads(metadata_path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{context}: data/metadata.json is not valid JSON: {error}") from error

    episodes = []
    try:
        with h5py.File(hdf5_path, "r") as file:
            groups = sorted(
                ((int(match.group(1)), key) for key in file.keys() if (match := EPISODE_GROUP.match(key))),
            )
            if not groups:
                raise DatasetError(f"{context}: main_data.hdf5 holds no episode_{{i}} groups (empty dataset)")
            for episode_id, key in groups:
                where = f"{context}, {key}"
                group = file[key]
                missing = [k for k in EPISODE_KEYS if k not in group]
                if missing:
                    raise DatasetError(f"{where}: missing key(s) {missing}; found {sorted(group.keys())}")
                if not isinstance(group["observations"], h5py.Dataset):
                    raise DatasetError(
                        f"{where}: 'observations' is a group (a Dict observation space); only Box "
                        "observations can be flattened into a trajectory dataset"
                    )
                episodes.append((where, {k: group[k][()] for k in EPISODE_KEYS}))
    except DatasetError:
        raise
    except (OSError, KeyError, RuntimeError) as error:
        raise DatasetError(
            f"{context}: main_data.hdf5 cannot be read (truncated or corrupt file?): {error}"
        ) from error

    expected = metadata.get("total_episodes")
    if expected is not None and int(expected) != len(episodes):
        raise DatasetError(
            f"{context}: metadata.json says total_episodes={expected} but main_data.hdf5 holds "
            f"{len(episodes)} episodes (truncated or partly written dataset?)"
        )

    parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                          ("observations", "next_observations", "actions", "rewards",
                                           "terminals", "timeouts")}
    unflagged = 0
    for where, raw in episodes:
        steps = np.asarray(raw["actions"]).shape[0]
        observations = as_float32(raw["observations"], where, "observations")
        if observations.ndim == 1:
            observations = observations[:, None]
        if observations.shape[0] != steps + 1:
            raise DatasetError(
                f"{where}: 'observations' must have one row more than 'actions' (the final observation); "
                f"got {observations.shape[0]} observations for {steps} actions"
            )
        lengths = {k: np.asarray(raw[k]).shape[0] for k in ("actions", "rewards", "terminations", "truncations")}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"{where}: mismatched lengths {lengths}")
        if steps == 0:
            raise DatasetError(f"{where}: episode has 0 steps")
        actions = as_float32(raw["actions"], where, "actions")
        if actions.ndim == 1:
            actions = actions[:, None]
        terminals = as_flags(raw["terminations"], where, "terminations").copy()
        timeouts = as_flags(raw["truncations"], where, "truncations").copy()
        if not (terminals[-1] or timeouts[-1]):
            unflagged += 1
            timeouts[-1] = True
        if (terminals[:-1] | timeouts[:-1]).any():
            raise DatasetError(f"{where}: episode has a termination or truncation before its last step")
        episode = {"observations": observations[:-1], "next_observations": observations[1:],
                   "actions": actions, "rewards": as_float32(raw["rewards"], where, "rewards"),
                   "terminals": terminals, "timeouts": timeouts}
        check_arrays(episode, where)  # per episode, so an error names the episode
        for key, values in episode.items():
            parts[key].append(values)

    env_id = _env_id(metadata) or str(metadata.get("dataset_id", path.name))
    default_min, default_max = reference_scores(env_id)
    ref_min = metadata.get("ref_min_score", default_min)
    ref_max = metadata.get("ref_max_score", default_max)
    dataset = TrajectoryDataset(
        **{key: np.concatenate(values) for key, values in parts.items()},
        metadata=DatasetMetadata(
            name=name or str(metadata.get("dataset_id", path.name)),
            env_id=env_id,
            source=f"minari:{path}",
            ref_min_score=None if ref_min is None else float(ref_min),
            ref_max_score=None if ref_max is None else float(ref_max),
            extra={"unflagged_episode_ends": unflagged},
        ),
    )
    if unflagged:
        warnings.warn(
            f"{context}: {unflagged} episode(s) end with neither termination nor truncation; their last "
            "step is marked as a timeout",
            stacklevel=2,
        )
    expected_steps = metadata.get("total_steps")
    if expected_steps is not None and int(expected_steps) != dataset.num_transitions:
        raise DatasetError(
            f"{context}: metadata.json says total_steps={expected_steps} but the episodes hold "
            f"{dataset.num_transitions} steps"
        )
    return dataset
