"""WKV6 as a plain PyTorch per-token loop, and the matrix-state loop it shares with WKV5: the definitions
the C++ kernels are tested against. Same arguments, state layout (key index first) and results as
``drwkv.ops.wkv6``; autograd differentiates them in every input, so they also give reference gradients.
"""
from __future__ import annotations

import torch


def matrix_state_scan(r, k, v, decay, u, state):
    """The v5/v6 loop. r, k, v, decay: (B, T, H, N), decay the per-step factors in (0, 1); u (H, N);
    state (B, H, N, N) or None."""
    B, T, H, N = r.shape
    S = r.new_zeros(B, H, N, N) if state is None else state
    ys = []
    for t in range(T):
        kv = k[:, t, :, :, None] * v[:, t, :, None, :]  # (B, H, N_key, N_value)
        ys.append(torch.einsum("bhi,bhij->bhj", r[:, t], u[..., None] * kv + S))
        S = decay[:, t, :, :, None] * S + kv
    y = torch.stack(ys, dim=1) if ys else v.new_zeros(v.shape)
    return y, S


def wkv6(r, k, v, w, u, state=None):
    """WKV6: r, k, v and the raw data-dependent decay w (B, T, H, N); u (H, N); state (B, H, N, N)."""
    return matrix_state_scan(r, k, v, torch.exp(-torch.exp(w)), u, state)
