"""Chunked pure-PyTorch WKV5/WKV6: the fast baseline the C++ kernels are benchmarked against.

Same arguments and results as ``drwkv.ops.wkv5/wkv6`` (raw decay w, state key index first); autograd
gives the backward. The sequence is cut into chunks of ``chunk`` tokens; inside a chunk everything is a
batched matmul, and only the chunk-to-chunk state update is a Python loop (T / chunk steps).

Stability without clamping the decay. With log decays lw = -exp(w) <= 0 and A the inclusive cumulative
sum inside a chunk, token s reaches token t > s through exp(A_{t-1} - A_s) <= 1. The usual chunked form
factors this as exp(A_{t-1}) * exp(-A_s), whose second factor overflows float32 once the decay over a
chunk exceeds e^88 (w = 4 gives e^-54.6 per step, so after two steps). Here every factor is itself a
decay, i.e. has an exponent <= 0:
  * chunk to chunk: the state enters token t as exp(A_{t-1}) and token s leaves for the chunk end as
    exp(A_last - A_s);
  * inside a chunk, cut into sub-chunks of ``sub`` tokens: a pair (t in sub-chunk p, s in an earlier
    sub-chunk q) factors through q's last token b: exp(A_{t-1} - A_b) * exp(A_b - A_s), both <= 1, so
    each (p, q) block is one small matmul;
  * pairs in the same sub-chunk use exp(A_{t-1} - A_s) directly (a sub x sub x N tensor per sub-chunk).
Exponents that would be positive (pairs not in causal order) are replaced by -inf before exp, so no
inf ever appears, in the forward or the backward.
"""
from __future__ import annotations

import torch


def _causal_exp(exponent: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """exp(exponent) where ``keep``, exactly 0 elsewhere (without evaluating exp there)."""
    return torch.exp(exponent.masked_fill(~keep, float("-inf")))


def wkv_chunked(r, k, v, log_decay, u, state=None, chunk: int = 32, sub: int = 8):
    """Chunked WKV over per-token log decays ``log_decay`` (B,T,H,N), all <= 0.

    Returns (y, final_state) like ``drwkv.reference``.
    """
    if chunk % sub:
        raise ValueError(f"chunk ({chunk}) must be a multiple of sub ({sub})")
    B, T, H, N = r.shape
    if state is None:
        state = r.new_zeros(B, H, N, N)
    pad = (-T) % chunk
    if pad:
        # Padding tokens have k = v = 0 (no contribution) and decay 1 (log decay 0): the state passes
        # through them unchanged.
        r, k, v, log_decay = (torch.nn.functional.pad(x, (0, 0, 0, 0, 0, pad)) for x in (r, k, v, log_decay))
    C, L, m, l = (T + pad) // chunk, chunk, chunk // sub, sub

    def chunks(x):  # (B, T, H, N) -> (B, H, C, L, N)
        return x.view(B, C, L, H, N).permute(0, 3, 1, 2, 4)

    r, k, v, lw = chunks(r), chunks(k), chunks(v), chunks(log_decay)
    A = lw.cumsum(-2)  # A_t: inclusive, from the chunk start
    A_prev = A - lw  # A_{t-1}
    A_last = A[..., -1:, :]

    # ---- inside a chunk: an L x L attention matrix assembled from sub-chunk blocks -----------------
    # same sub-chunk, s < t: exp(A_{t-1} - A_s) per pair, all sub-chunks at once
    rs, ks = r.reshape(B, H, C, m, l, N), k.reshape(B, H, C, m, l, N)
    As, As_prev = A.reshape(B, H, C, m, l, N), A_prev.reshape(B, H, C, m, l, N)
    t_idx = torch.arange(l, device=r.device)
    before = t_idx[None, :] < t_idx[:, None]  # (t, s): s before t
    pair_decay = _causal_exp(As_prev[..., :, None, :] - As[..., None, :, :], before[..., None])
    diagonal = ((rs[..., :, None, :] * pair_decay) * ks[..., None, :, :]).sum(-1)  # (B,H,C,m,l,l)
    # sub-chunk q to every later token t: through q's last token b, exp(A_{t-1} - A_b) exp(A_b - A_s)
    columns = []
    for q in range(m):
        below = (q + 1) * l  # the rows after sub-chunk q
        parts = [r.new_zeros(B, H, C, q * l, l)] if q else []
        parts.append(diagonal[:, :, :, q])
        if below < L:
            A_b = As[:, :, :, q, -1:, :]  # (B,H,C,1,N)
            left = r[..., below:, :] * torch.exp(A_prev[..., below:, :] - A_b)
            right = ks[:, :, :, q] * torch.exp(A_b - As[:, :, :, q])
            parts.append(left @ right.transpose(-1, -2))
        columns.append(torch.cat(parts, dim=-2) if len(parts) > 1 else parts[0])
    att = torch.cat(columns, dim=-1) if m > 1 else columns[0]  # (B,H,C,L,L), zero above the diagonal
    y = att @ v + (r * u[:, None, None, :] * k).sum(-1, keepdim=True) * v

    # ---- chunk to chunk: the state -------------------------------------------------------------------
    k_to_end = k * torch.exp(A_last - A)  # token s decayed to the chunk end
    delta = k_to_end.transpose(-1, -2) @ v  # (B,H,C,N,N) each chunk's own contribution
    chunk_decay = torch.exp(A_last).squeeze(-2)[..., None]  # (B,H,C,N,1)
    states = []
    S = state
    for c in range(C):
        states.append(S)
        S = chunk_decay[:, :, c] * S + delta[:, :, c]
    S_in = torch.stack(states, dim=2)  # (B,H,C,N,N): the state entering each chunk
    y = y + (r * torch.exp(A_prev)) @ S_in

    y = y.permute(0, 2, 3, 1, 4).reshape(B, C * L, H, N)[:, :T]
    return y, S


def wkv6(r, k, v, w, u, state=None, chunk: int = 32, sub: int = 8):
    """Chunked WKV6 (w: (B,T,H,N) raw decay)."""
    return wkv_chunked(r, k, v, -torch.exp(w), u, state, chunk, sub)


def wkv5(r, k, v, w, u, state=None, chunk: int = 32, sub: int = 8):
    """Chunked WKV5 (w: (H,N) raw decay, the same at every step)."""
    return wkv_chunked(r, k, v, (-torch.exp(w)).expand(r.shape), u, state, chunk, sub)
