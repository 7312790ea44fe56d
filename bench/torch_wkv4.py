"""A fast pure-PyTorch WKV4, the competitor of the C++ kernel in bench_wkv4.py (not a library API).

The sequence is cut into chunks of L tokens; inside a chunk every output is computed at once, as a masked
(L x L) form. Output t is a weighted average of v over the chunk's earlier tokens i < t (log-weight
(t-1-i) lw + k_i), the current token (log-weight u + k_t) and the carried state (log-weight t lw + pp,
values aa and bb). Before exp, every log-weight is shifted by the largest one of its (t, channel): the
max-shift of the per-token recurrence applied to the whole chunk, so nothing overflows and nothing is
clamped. Between chunks the state is carried in the kernel's (aa, bb, pp) form, and its pp is the same
running maximum the recurrence keeps: pp_T = max(pp_0 + T lw, max_i k_i + (T-1-i) lw).

Memory is O(B L^2 C) per chunk (autograd keeps one such tensor per chunk), time O(B T L C).
"""
from __future__ import annotations

import torch

from drwkv.ops.wkv4.reference import wkv4_initial_state


def wkv4_chunked(k, v, w, u, state=None, chunk: int = 64):
    """Same arguments and results as ``drwkv.ops.wkv4``: k, v (B,T,C); w, u (C,); state (B,3,C) or None."""
    B, T, C = k.shape
    if state is None:
        state = wkv4_initial_state(B, C, k.dtype, k.device)
    aa, bb, pp = state.unbind(1)
    lw = -torch.exp(w)
    ys = []
    for start in range(0, T, chunk):
        kc, vc = k[:, start : start + chunk], v[:, start : start + chunk]
        L = kc.shape[1]
        steps = torch.arange(L, dtype=k.dtype, device=k.device)
        lag = steps[:, None] - 1 - steps[None, :]  # (t, i) -> t - 1 - i
        earlier = (lag >= 0)[None, :, :, None]  # i < t
        log_earlier = (lag[None, :, :, None] * lw + kc[:, None, :, :]).masked_fill(~earlier, float("-inf"))
        log_bonus = u + kc  # (B, L, C)
        log_state = steps[None, :, None] * lw + pp[:, None, :]  # (B, L, C)
        # y does not depend on the shift's value (it cancels), so no gradient needs to flow through it.
        shift = torch.maximum(log_earlier.amax(2), torch.maximum(log_bonus, log_state)).detach()
        p_earlier = torch.exp(log_earlier - shift[:, :, None, :])  # (B, L_t, L_i, C)
        p_bonus = torch.exp(log_bonus - shift)
        p_state = torch.exp(log_state - shift)
        num = (p_earlier * vc[:, None]).sum(2) + p_bonus * vc + p_state * aa[:, None]
        den = p_earlier.sum(2) + p_bonus + p_state * bb[:, None]
        ys.append(num / den)

        # The state after the chunk, max-shifted by its own (differentiable: pp is an output) maximum.
        log_carry = (L - 1 - steps)[None, :, None] * lw + kc  # (B, L, C)
        log_carry_state = L * lw + pp
        new_pp = torch.maximum(log_carry.amax(1), log_carry_state)
        q = torch.exp(log_carry - new_pp[:, None])
        q_state = torch.exp(log_carry_state - new_pp)
        aa = (q * vc).sum(1) + q_state * aa
        bb = q.sum(1) + q_state * bb
        pp = new_pp
    y = torch.cat(ys, dim=1) if ys else v.new_zeros(v.shape)
    return y, torch.stack([aa, bb, pp], dim=1)
