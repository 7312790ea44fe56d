"""Plain PyTorch per-token loops that define the WKV math.

These are the ground truth the C++ kernels are tested against (and the slowest baseline in the
benchmarks). They follow ``drwkv.ops`` exactly: same arguments, same state layout, raw decay ``w``
(per-step decay factor ``exp(-exp(w))``), ``(y, final_state)`` returned. Autograd differentiates them
in every input, so they also give reference gradients.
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
    a = aa * exp(pp), b = bb * exp(pp).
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


def _wkv_matrix_state(r, k, v, decay, u, state):
    """Shared v5/v6 loop. decay: (B, T, H, N) per-step factors in (0, 1)."""
    B, T, H, N = r.shape
    S = r.new_zeros(B, H, N, N) if state is None else state
    ys = []
    for t in range(T):
        kv = k[:, t, :, :, None] * v[:, t, :, None, :]  # (B, H, N_key, N_value)
        ys.append(torch.einsum("bhi,bhij->bhj", r[:, t], u[..., None] * kv + S))
        S = decay[:, t, :, :, None] * S + kv
    y = torch.stack(ys, dim=1) if ys else v.new_zeros(v.shape)
    return y, S


def wkv5(r, k, v, w, u, state=None):
    """WKV5: r, k, v (B, T, H, N); w, u (H, N); state (B, H, N, N) with the key index first."""
    decay = torch.exp(-torch.exp(w)).expand(r.shape)
    return _wkv_matrix_state(r, k, v, decay, u, state)


def wkv6(r, k, v, w, u, state=None):
    """WKV6: as WKV5 but with a data-dependent decay w of shape (B, T, H, N)."""
    return _wkv_matrix_state(r, k, v, torch.exp(-torch.exp(w)), u, state)
