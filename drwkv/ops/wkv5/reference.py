"""WKV5 as a plain PyTorch per-token loop: WKV6's matrix-state loop with one decay for every step. Same
arguments, state layout (key index first) and results as ``drwkv.ops.wkv5``."""
from __future__ import annotations

import torch

from drwkv.ops.wkv6.reference import matrix_state_scan


def wkv5(r, k, v, w, u, state=None):
    """WKV5: r, k, v (B, T, H, N); raw decay w and u (H, N); state (B, H, N, N) with the key index first."""
    decay = torch.exp(-torch.exp(w)).expand(r.shape)
    return matrix_state_scan(r, k, v, decay, u, state)
