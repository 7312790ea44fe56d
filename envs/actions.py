"""The check every environment's ``step`` makes on its action, so that a bad action fails with a one-line
``ValueError`` naming the environment instead of deep inside numpy or MuJoCo."""
from __future__ import annotations

import numpy as np


def checked_action(action, size: int, env_name: str) -> np.ndarray:
    """``action`` as a float64 array of shape ``(size,)`` with finite values."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{env_name}: action must be {size} numbers, got {action!r}") from exc
    if a.shape != (size,):
        raise ValueError(f"{env_name}: action must have shape ({size},), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{env_name}: action must be finite, got {a.tolist()}")
    return a
