"""WKV7 as a plain PyTorch per-token loop: the definition the C++ kernel is tested against. Same
arguments, state layout (key index first) and results as ``drwkv.ops.wkv7``; autograd differentiates it
in every input, so it also gives reference gradients.
"""
from __future__ import annotations

import torch


def wkv7(r, w, k, v, a, b, state=None):
    """WKV7: r, w, k, v, a, b (B, T, H, N), w the raw decay; state (B, H, N, N) or None (zeros).

    Per head: S_t = (diag(d_t) + b_t a_t^T) S_{t-1} + k_t v_t^T with d_t = exp(-exp(w_t)), and
    y_t = S_t^T r_t (the output reads the updated state). Returns ``(y, final_state)``.
    """
    B, T, H, N = r.shape
    S = r.new_zeros(B, H, N, N) if state is None else state
    decay = torch.exp(-torch.exp(w))
    ys = []
    for t in range(T):
        sa = torch.einsum("bhi,bhij->bhj", a[:, t], S)  # what the removal key reads from the state
        S = (decay[:, t, :, :, None] * S + b[:, t, :, :, None] * sa[:, :, None, :]
             + k[:, t, :, :, None] * v[:, t, :, None, :])
        ys.append(torch.einsum("bhi,bhij->bhj", r[:, t], S))
    y = torch.stack(ys, dim=1) if ys else v.new_zeros(v.shape)
    return y, S
