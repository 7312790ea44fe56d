"""WKV4 as a plain PyTorch per-token loop: the definition the C++ kernel is tested against (and the slowest
baseline in the benchmarks). Same arguments, state layout and results as ``drwkv.ops.wkv4``; autograd
differentiates it in every input, so it also gives reference gradients.
"""
from __future__ import annotations

import torch

# The running exponent of an empty WKV4 state: exp(pp) is 0 for every practical purpose, yet finite,
# so the max-trick below never sees -inf - -inf.
WKV4_EMPTY_EXPONENT = -1e38


def wkv4_initial_state(batch: int, channels: int, dtype=torch.float32, device="cpu") -> torch.Tensor:
    """The zero WKV4 state (B, 3, C): aa = bb = 0 and pp = -1e38."""
    state = torch.zeros(batch, 3, channels, dtype=dtype, device=device)
    state[:, 2] = WKV4_EMPTY_EXPONENT
    return state


def wkv4(k, v, w, u, state=None):
    """WKV4 by the numerically stable per-token recurrence.

    k, v: (B, T, C); w, u: (C,); state: (B, 3, C) holding (aa, bb, pp), where the true sums are
    a = aa * exp(pp), b = bb * exp(pp). The raw decay w gives the per-step factor exp(-exp(w)).
    """
    B, T, C = k.shape
    if state is None:
        state = wkv4_initial_state(B, C, k.dtype, k.device)
    aa, bb, pp = state[:, 0], state[:, 1], state[:, 2]
    lw = -torch.exp(w)
    ys = []
    for t in range(T):
        kt, vt = k[:, t], v[:, t]
        q = torch.maximum(pp, u + kt)
        e1, e2 = torch.exp(pp - q), torch.exp(u + kt - q)
        ys.append((e1 * aa + e2 * vt) / (e1 * bb + e2))
        q = torch.maximum(pp + lw, kt)
        e1, e2 = torch.exp(pp + lw - q), torch.exp(kt - q)
        aa, bb, pp = e1 * aa + e2 * vt, e1 * bb + e2, q
    y = torch.stack(ys, dim=1) if ys else v.new_zeros(v.shape)
    return y, torch.stack([aa, bb, pp], dim=1)
