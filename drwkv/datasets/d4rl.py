"""D4RL's HDF5 layout: one file of flat per-step arrays; episodes end where terminals or timeouts is set.

Root datasets ``observations`` (N, obs_dim), ``actions`` (N, act_dim), ``rewards`` (N,), ``terminals``
(N,), ``timeouts`` (N,), optionally ``next_observations``; D4RL's own files add ``infos/*`` and
``metadata/*``, which we ignore except for our own ``metadata/drwkv_*`` entries written below.
"""
from __future__ import annotations

import json
import os
import re
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np

from drwkv.datasets.reference_scores import reference_scores
from drwkv.datasets.trajectories import DatasetMetadata, TrajectoryDataset
from drwkv.datasets.validation import DatasetError, as_flags, as_float32

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
# Our metadata lives under metadata/ as scalar datasets, the way D4RL stores its own (attributes are
# invisible to D4RL's loader, which walks datasets only).
METADATA_PREFIX = "metadata/drwkv_"


# D4RL's locomotion datasets by file name (hopper-medium-v2, ant-medium-expert-v0, ...): their environment,
# which D4RL's files do not record, as gymnasium's v5 (the MuJoCo version the package's own builds use).
D4RL_ENVIRONMENTS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5",
                     "ant": "Ant-v5"}
D4RL_NAME = re.compile(r"^(hopper|halfcheetah|walker2d|ant)-(random|medium|medium-replay|medium-expert|expert)"
                       r"(-v[0-2])?$")


def d4rl_environment(name: str) -> str | None:
    """The gymnasium v5 id of a D4RL locomotion dataset name ('hopper-medium-v2' -> 'Hopper-v5'), else None."""
    match = D4RL_NAME.match(name.lower())
    return D4RL_ENVIRONMENTS[match.group(1)] if match else None


def _read_text(group: h5py.Group, key: str) -> str | None:
    if key not in group:
        return None
    value = group[key][()]
    return value.decode() if isinstance(value, bytes) else str(value)


def _read_float(group: h5py.Group, key: str) -> float | None:
    if key not in group:
        return None
    value = float(group[key][()])
    return None if np.isnan(value) else value


_TEXT_METADATA = ("name", "env_id", "source", "extra_json", "env_kwargs_json")
_FLOAT_METADATA = ("ref_min_score", "ref_max_score", "max_episode_steps")


def _read_hdf5(path: Path, context: str) -> tuple[dict, np.ndarray | None, dict]:
    """The file's required arrays, its ``next_observations`` (None when absent) and our metadata entries
    (None for each one absent), as stored; a ``DatasetError`` for a file that is not a D4RL file."""
    try:
        with h5py.File(path, "r") as file:
            missing = [key for key in REQUIRED_KEYS if key not in file]
            if missing:
                raise DatasetError(
                    f"{context}: missing key(s) {missing}; found {sorted(file.keys())}. "
                    f"A D4RL file needs {list(REQUIRED_KEYS)}"
                )
            not_datasets = [key for key in REQUIRED_KEYS if not isinstance(file[key], h5py.Dataset)]
            if not_datasets:
                raise DatasetError(f"{context}: {not_datasets} must be datasets, not groups")
            raw = {key: file[key][()] for key in REQUIRED_KEYS}
            next_observations = file["next_observations"][()] if "next_observations" in file else None
            stored = {key: _read_text(file, METADATA_PREFIX + key) for key in _TEXT_METADATA}
            stored.update({key: _read_float(file, METADATA_PREFIX + key) for key in _FLOAT_METADATA})
    except DatasetError:
        raise
    except (OSError, KeyError, RuntimeError) as error:
        # h5py reports a cut-off file as OSError ("truncated file: eof = ..."), at open or at read.
        raise DatasetError(f"{context}: cannot be read as HDF5 (truncated or corrupt file?): {error}") from error
    return raw, next_observations, stored


def read_d4rl(path: str | os.PathLike, env_id: str | None = None, name: str | None = None) -> TrajectoryDataset:
    """Reads a D4RL-layout HDF5 file from a local path into a validated ``TrajectoryDataset``.

    ``env_id`` overrides what the file says (D4RL's own files do not say); reference scores come from
    the file's metadata if present, else from D4RL's table by environment family (hopper, ...).
    A trailing partial episode is kept in the flat arrays, counted in ``partial_tail_steps`` and
    reported with a warning.
    """
    path = Path(path)
    context = f"D4RL file {str(path)!r}"
    if not path.is_file():
        raise DatasetError(f"{context}: no such file")
    raw, next_observations, stored = _read_hdf5(path, context)

    arrays = {
        "observations": as_float32(raw["observations"], context, "observations"),
        "actions": as_float32(raw["actions"], context, "actions"),
        "rewards": as_float32(raw["rewards"], context, "rewards"),
        "terminals": as_flags(raw["terminals"], context, "terminals"),
        "timeouts": as_flags(raw["timeouts"], context, "timeouts"),
    }
    # D4RL stores rewards/terminals as (N,); some conversions store (N, 1).
    for key in ("rewards", "terminals", "timeouts"):
        if arrays[key].ndim == 2 and arrays[key].shape[1] == 1:
            arrays[key] = arrays[key][:, 0]
    if next_observations is not None:
        next_observations = as_float32(next_observations, context, "next_observations")

    env = env_id or stored["env_id"] or d4rl_environment(path.stem) or path.stem
    if not (env_id or stored["env_id"]) and env != path.stem:
        print(f"{path.name}: a D4RL file, which records no environment: evaluated in {env} (gymnasium's v5 of "
              f"D4RL's {path.stem.split('-')[0]}; --env-id chooses another)", file=sys.stderr)
    default_min, default_max = reference_scores(env if env_id or stored["env_id"] else path.name)
    metadata = DatasetMetadata(
        name=name or stored["name"] or path.stem,
        env_id=env,
        source=stored["source"] or f"d4rl-hdf5:{path}",
        ref_min_score=stored["ref_min_score"] if stored["ref_min_score"] is not None else default_min,
        ref_max_score=stored["ref_max_score"] if stored["ref_max_score"] is not None else default_max,
        extra=json.loads(stored["extra_json"]) if stored["extra_json"] else {},
        # The recorded environment's settings belong to the stored id, not to an id given instead.
        env_kwargs=json.loads(stored["env_kwargs_json"]) if stored["env_kwargs_json"] and not env_id else {},
        max_episode_steps=(int(stored["max_episode_steps"])
                           if stored["max_episode_steps"] is not None and not env_id else None),
    )
    try:
        dataset = TrajectoryDataset(**arrays, next_observations=next_observations, metadata=metadata)
    except DatasetError as error:
        raise DatasetError(f"{context}: {error}") from error
    if dataset.partial_tail_steps:
        warnings.warn(
            f"{context}: the last {dataset.partial_tail_steps} steps form a partial episode (no terminal "
            f"or timeout at the end); they are kept in the flat arrays but are not one of the "
            f"{dataset.num_episodes} complete episodes",
            stacklevel=2,
        )
    return dataset


def write_d4rl(dataset: TrajectoryDataset, path: str | os.PathLike, compression: str | None = "gzip") -> Path:
    """Writes ``dataset`` in D4RL's layout (readable by D4RL-style loaders and by ``read_d4rl``).

    The file is written to a temporary name and renamed, so an interrupted build never leaves a
    truncated file under the final name.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    meta = dataset.metadata
    with h5py.File(partial, "w") as file:
        for key, values in dataset.arrays().items():
            # shuffle+gzip compresses float observations well; track_times=False keeps bytes reproducible.
            file.create_dataset(key, data=values, compression=compression,
                                shuffle=compression is not None, track_times=False)
        scalars = {
            "name": meta.name,
            "env_id": meta.env_id,
            "source": meta.source,
            "ref_min_score": np.nan if meta.ref_min_score is None else meta.ref_min_score,
            "ref_max_score": np.nan if meta.ref_max_score is None else meta.ref_max_score,
            "extra_json": json.dumps(meta.extra, sort_keys=True),
            "env_kwargs_json": json.dumps(meta.env_kwargs, sort_keys=True),
            "max_episode_steps": np.nan if meta.max_episode_steps is None else meta.max_episode_steps,
        }
        for key, value in scalars.items():
            file.create_dataset(METADATA_PREFIX + key, data=value, track_times=False)
    os.replace(partial, path)
    return path
