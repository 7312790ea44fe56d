"""Minari dataset folders, read from a local path without the minari package.

A dataset folder holds ``data/metadata.json`` and ``data/main_data.hdf5``; the HDF5 file has one group
``episode_{i}`` per episode (ids 0 .. n-1) with ``observations`` (T+1 rows: the final observation is
included), ``actions``, ``rewards``, ``terminations`` and ``truncations`` (T rows each).

The metadata says what the arrays mean, and is read before them: the storage format (``data_format``;
only Minari's default ``hdf5`` is read), the observation and action spaces (only flat ``Box`` vectors
feed a decision model; image observations, which Minari stores JPEG-encoded by default, are refused
rather than read as bytes) and the recorded environment (``env_spec``, or ``eval_env_spec`` where the
dataset names a separate evaluation environment), with its constructor kwargs and time limit.
"""
from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.trajectories import DatasetMetadata, TrajectoryDataset
from drwkv.datasets.validation import DatasetError, as_flags, as_float32, check_arrays

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
EPISODE_GROUP = re.compile(r"^episode_(\d+)$")
JPEG_MAGIC = (0xFF, 0xD8, 0xFF)  # the first bytes of every JPEG file


def _data_dir(path: Path) -> Path:
    """Accepts the dataset folder itself or its ``data`` subfolder."""
    if (path / "data" / "main_data.hdf5").is_file() or (path / "data" / "metadata.json").is_file():
        return path / "data"
    return path


def _json_value(metadata: dict, key: str) -> Any:
    """A metadata entry that Minari stores either as a JSON string or as an object."""
    value = metadata.get(key)
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return None
    return value


def _recorded_env(metadata: dict, context: str) -> tuple[str | None, dict, int | None]:
    """The environment id, constructor kwargs and time limit the dataset recorded (evaluation env first)."""
    for key in ("eval_env_spec", "env_spec"):
        spec = _json_value(metadata, key)
        if isinstance(spec, dict) and isinstance(spec.get("id"), str):
            kwargs = spec.get("kwargs") or {}
            if not isinstance(kwargs, dict):
                raise DatasetError(f"{context}: metadata.json {key}.kwargs must be an object, got {kwargs!r}")
            steps = spec.get("max_episode_steps")
            return spec["id"], dict(kwargs), None if steps is None else int(steps)
    return None, {}, None


def _describe_space(space: dict) -> str:
    shape = "x".join(str(n) for n in space.get("shape") or ())
    return f"{space.get('type')} {shape} {space.get('dtype', '')}".strip()


def _check_spaces(metadata: dict, context: str) -> None:
    """Only flat Box observations and actions can become a trajectory dataset; say so before reading."""
    for key, what in (("observation_space", "observations"), ("action_space", "actions")):
        space = _json_value(metadata, key)
        if not isinstance(space, dict):
            continue  # older or hand-written datasets: the arrays themselves are checked below
        if space.get("type") != "Box":
            raise DatasetError(f"{context}: {what} are a {space.get('type')} space; only flat Box {what} "
                               "(vectors) can be read into a trajectory dataset")
        shape = space.get("shape") or ()
        if len(shape) != 1:
            if what == "observations" and space.get("dtype") == "uint8" and len(shape) in (2, 3):
                encoding = "JPEG-encoded" if metadata.get("jpeg_encoding", True) else "raw"
                raise DatasetError(f"{context}: observations are {_describe_space(space)} images ({encoding}); "
                                   "image observations are not supported yet (the models take flat vectors)")
            raise DatasetError(f"{context}: {what} are {_describe_space(space)}; only flat (1-D) Box {what} "
                               "can be read into a trajectory dataset")


def _check_observation_array(values: np.ndarray, where: str) -> None:
    """The arrays-level twin of ``_check_spaces``, for datasets whose metadata names no spaces."""
    if values.dtype == object or values.ndim > 2:
        raise DatasetError(f"{where}: 'observations' have shape {values.shape[1:]} per step (dtype {values.dtype}); "
                           "image observations are not supported yet (the models take flat vectors)")
    if values.dtype == np.uint8 and values.ndim == 2 and values.shape[1] >= 3 and \
            (values[:, :3] == JPEG_MAGIC).all():
        raise DatasetError(f"{where}: 'observations' are JPEG-encoded images (every row starts with a JPEG "
                           "header); image observations are not supported yet")


def _contiguous_groups(file: h5py.File, context: str) -> list[tuple[int, str]]:
    groups = sorted((int(match.group(1)), key) for key in file.keys() if (match := EPISODE_GROUP.match(key)))
    if not groups:
        raise DatasetError(f"{context}: main_data.hdf5 holds no episode_{{i}} groups (empty dataset)")
    ids = [episode_id for episode_id, _ in groups]
    if ids != list(range(len(ids))):
        missing = sorted(set(range(ids[-1] + 1)) - set(ids))
        shown = ", ".join(f"episode_{i}" for i in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise DatasetError(f"{context}: episode ids are not contiguous: missing {shown} of episode_0 .. "
                           f"episode_{ids[-1]} (a partly written or edited dataset?)")
    return groups


def _read_metadata(path: Path, data_dir: Path, context: str) -> dict:
    """The folder's metadata.json, after checking the layout and the storage format."""
    metadata_path, hdf5_path = data_dir / "metadata.json", data_dir / "main_data.hdf5"
    if not path.is_dir():
        raise DatasetError(f"{context}: no such folder")
    layout = "a Minari folder has data/metadata.json and data/main_data.hdf5"
    if not metadata_path.is_file():
        raise DatasetError(f"{context}: missing {metadata_path} ({layout})")
    try:
        metadata = json.loads(metadata_path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{context}: data/metadata.json is not valid JSON: {error}") from error
    data_format = metadata.get("data_format", "hdf5")
    if data_format != "hdf5":
        raise DatasetError(f"{context}: stored in Minari's {data_format!r} format; only the 'hdf5' format "
                           "(Minari's default) is supported. Re-create the dataset with data_format='hdf5'")
    if not hdf5_path.is_file():
        raise DatasetError(f"{context}: missing {hdf5_path} ({layout})")
    return metadata


def _read_episodes(hdf5_path: Path, context: str) -> list[tuple[str, dict]]:
    """Every episode group's raw arrays, in id order, each with where it came from (for errors)."""
    episodes = []
    try:
        with h5py.File(hdf5_path, "r") as file:
            for _, key in _contiguous_groups(file, context):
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
    return episodes


def _episode_arrays(where: str, raw: dict) -> tuple[dict[str, np.ndarray], bool]:
    """One episode in the trajectory layout, and whether its end had no flag (it is then a timeout)."""
    steps = np.asarray(raw["actions"]).shape[0]
    _check_observation_array(np.asarray(raw["observations"]), where)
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
    unflagged = not (terminals[-1] or timeouts[-1])
    if unflagged:
        timeouts[-1] = True
    if (terminals[:-1] | timeouts[:-1]).any():
        raise DatasetError(f"{where}: episode has a termination or truncation before its last step")
    episode = {"observations": observations[:-1], "next_observations": observations[1:],
               "actions": actions, "rewards": as_float32(raw["rewards"], where, "rewards"),
               "terminals": terminals, "timeouts": timeouts}
    check_arrays(episode, where)  # per episode, so an error names the episode
    return episode, unflagged


def read_minari(path: str | os.PathLike, name: str | None = None, env_id: str | None = None) -> TrajectoryDataset:
    """Reads a local Minari dataset folder into a validated ``TrajectoryDataset``.

    Episode boundaries are explicit in Minari, so every episode is complete. An episode whose last step
    is neither terminated nor truncated is counted (``metadata.extra['unflagged_episode_ends']``),
    reported with a warning, and marked as a timeout at its last step so the boundary survives.
    ``env_id`` names the environment of a dataset whose metadata names none (or overrides it; the
    recorded kwargs and time limit are kept only when it is the recorded id).
    """
    path = Path(path).expanduser()
    data_dir = _data_dir(path)
    context = f"Minari dataset {str(path)!r}"
    metadata = _read_metadata(path, data_dir, context)
    _check_spaces(metadata, context)
    recorded_id, env_kwargs, max_episode_steps = _recorded_env(metadata, context)
    if env_id is not None and env_id != recorded_id:
        env_kwargs, max_episode_steps = {}, None  # the recorded settings belong to another environment
    env_id = env_id or recorded_id
    episodes = _read_episodes(data_dir / "main_data.hdf5", context)
    if env_id is None:
        raise DatasetError(f"{context}: the dataset names no environment (metadata.json has no env_spec); "
                           "name it with --env-id (e.g. --env-id Hopper-v5)")
    expected = metadata.get("total_episodes")
    if expected is not None and int(expected) != len(episodes):
        raise DatasetError(
            f"{context}: metadata.json says total_episodes={expected} but main_data.hdf5 holds "
            f"{len(episodes)} episodes (truncated or partly written dataset?)"
        )
    converted = [_episode_arrays(where, raw) for where, raw in episodes]
    unflagged = sum(flag for _, flag in converted)
    default_min, default_max = reference_scores(env_id)
    ref_min = metadata.get("ref_min_score", default_min)
    ref_max = metadata.get("ref_max_score", default_max)
    dataset = TrajectoryDataset(
        **{key: np.concatenate([episode[key] for episode, _ in converted]) for key in converted[0][0]},
        metadata=DatasetMetadata(
            name=name or str(metadata.get("dataset_id", path.name)),
            env_id=env_id,
            source=f"minari:{path}",
            ref_min_score=None if ref_min is None else float(ref_min),
            ref_max_score=None if ref_max is None else float(ref_max),
            extra={"unflagged_episode_ends": unflagged},
            env_kwargs=env_kwargs,
            max_episode_steps=max_episode_steps,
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
