"""Checks shared by every dataset reader and builder; each failure names the file and the array."""
from __future__ import annotations

from typing import Mapping

import numpy as np

# Rank of each per-step array: (N, dim) or (N,).
ARRAY_RANKS = {
    "observations": 2,
    "next_observations": 2,
    "actions": 2,
    "rewards": 1,
    "terminals": 1,
    "timeouts": 1,
}
FLAG_ARRAYS = ("terminals", "timeouts")


class DatasetError(ValueError):
    """A dataset file or array set is unusable; the message says which file, which key and why."""


def as_flags(values: np.ndarray, context: str, key: str) -> np.ndarray:
    """0/1 (or bool) episode flags as bool; anything else (2, 0.5, NaN) is an error, not truthiness."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        return values
    if not np.isin(values, (0, 1)).all():
        bad = np.unique(values[~np.isin(values, (0, 1))])[:5]
        raise DatasetError(f"{context}: {key!r} must hold only 0/1 or booleans, found {bad.tolist()}")
    return values.astype(bool)


def as_float32(values: np.ndarray, context: str, key: str) -> np.ndarray:
    values = np.asarray(values)
    if not (np.issubdtype(values.dtype, np.floating) or np.issubdtype(values.dtype, np.integer)):
        raise DatasetError(f"{context}: {key!r} must be numeric, got dtype {values.dtype}")
    return values.astype(np.float32, copy=False)


def check_arrays(arrays: Mapping[str, np.ndarray], context: str) -> None:
    """Shapes, lengths, dtypes and finiteness of a set of per-step arrays."""
    length = None
    for key, values in arrays.items():
        if not isinstance(values, np.ndarray):
            raise DatasetError(f"{context}: {key!r} must be a numpy array, got {type(values).__name__}")
        rank = ARRAY_RANKS[key]
        if values.ndim != rank:
            want = "(N, dim)" if rank == 2 else "(N,)"
            raise DatasetError(f"{context}: {key!r} must be {want}, got shape {values.shape}")
        if values.shape[0] == 0:
            raise DatasetError(f"{context}: {key!r} is empty (0 steps); the dataset has no data")
        if length is None:
            length = values.shape[0]
        elif values.shape[0] != length:
            lengths = {k: v.shape[0] for k, v in arrays.items()}
            raise DatasetError(f"{context}: arrays have mismatched lengths {lengths}")
        if key in FLAG_ARRAYS:
            if values.dtype != np.bool_:
                raise DatasetError(f"{context}: {key!r} must be bool, got dtype {values.dtype}")
        elif not np.issubdtype(values.dtype, np.floating):
            raise DatasetError(f"{context}: {key!r} must be floating point, got dtype {values.dtype}")
        else:
            finite = np.isfinite(values)
            if not finite.all():
                bad_rows = np.flatnonzero(~finite.reshape(values.shape[0], -1).all(axis=1))
                raise DatasetError(
                    f"{context}: {key!r} has {bad_rows.size} step(s) with NaN or inf "
                    f"(first at step {int(bad_rows[0])})"
                )
    if "next_observations" in arrays and arrays["next_observations"].shape != arrays["observations"].shape:
        raise DatasetError(
            f"{context}: 'next_observations' shape {arrays['next_observations'].shape} differs from "
            f"'observations' shape {arrays['observations'].shape}"
        )
