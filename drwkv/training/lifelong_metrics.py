"""Lifelong-learning scores from a success matrix ``c[i, j]``: success on task j after learning task i.

Rows are stages (after the i-th task of the order), columns are tasks in the same order.
- ``J_LRL`` after stage k (the paper's Eq. 2): the mean success over the tasks learned so far, c[k, :k+1].
- LIBERO's forward transfer, ``FWT = mean_k c[k, k]`` (success on a task right after learning it; LIBERO
  averages over checkpoints taken during the task, we evaluate once at its end).
- LIBERO's negative backward transfer, ``NBT = mean_{k<K-1} mean_{t>k} (c[k, k] - c[t, k])``: how much is
  forgotten later (lower is better).
- LIBERO's area under the success curve, ``AUC = mean_k (c[k, k] + sum_{t>k} c[t, k]) / (K - k)``.
"""
from __future__ import annotations

import numpy as np


def j_lrl(success: np.ndarray) -> list[float]:
    stages = success.shape[0]
    return [float(success[k, : k + 1].mean()) for k in range(stages)]


def transfer_metrics(success: np.ndarray) -> dict[str, float | None]:
    """FWT, NBT and AUC over the stages completed so far (a square K x K matrix gives LIBERO's numbers)."""
    stages = success.shape[0]
    fwt = float(np.mean([success[k, k] for k in range(stages)]))
    nbt_terms = [np.mean(success[k, k] - success[k + 1 : stages, k]) for k in range(stages - 1)]
    auc_terms = [(success[k, k] + success[k + 1 : stages, k].sum()) / (stages - k) for k in range(stages)]
    return {"fwt": fwt, "nbt": float(np.mean(nbt_terms)) if nbt_terms else None, "auc": float(np.mean(auc_terms))}
