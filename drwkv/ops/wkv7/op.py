"""WKV7 (RWKV-7, "x070": a generalised delta rule) over ``torch.ops.drwkv.wkv7_forward/backward``
(csrc/wkv7/).

    y, s = wkv7(r, w, k, v, a, b, state=None)   # r, w, k, v, a, b: (B,T,H,N)   state: (B,H,N,N)

Per head, with the decay d_t = exp(-exp(w_t)) (w raw, as in wkv6):
S_t = (diag(d_t) + b_t a_t^T) S_{t-1} + k_t v_t^T and y_t = S_t^T r_t; the state's first index is the key
index. RWKV-7 passes a = -kk and b = kk * iclr (kk the normalised removal key). The kernel is exact for
any finite w, and its backward is exact in every input and in the initial state for any T. A NaN or an
infinity in any input is refused with a ValueError naming the argument, before anything is computed.
float16 and bfloat16 inputs are computed in float32 and the results cast back; under CPU autocast the
inputs may be of mixed dtypes and the op runs in float32 (its autocast rule).
"""
from __future__ import annotations

import torch

from drwkv.ops._contract import (check_contract, check_rank, check_rank_of, check_shape, check_tensors, empty,
                                 run_upcast, with_grads)
from drwkv.ops._registration import kernel, register_backward_op, register_float32_autocast

__all__ = ["wkv7"]

_TOKEN_INPUTS = ("r", "w", "k", "v", "a", "b")


def _layout(r, w, k, v, a, b, state) -> dict[str, tuple]:
    """The contract the C++ kernel checks (csrc/wkv7/wkv7.cpp): every input's shape from r's."""
    check_rank_of("wkv7", "r", r, 4, "(B,T,H,N)")
    B, T, H, N = r.shape
    layout = {name: (t, (B, T, H, N)) for name, t in zip(_TOKEN_INPUTS, (r, w, k, v, a, b))}
    return {**layout, "state": (state, (B, H, N, N))}


@torch.library.register_fake("drwkv::wkv7_forward")
def _forward_fake(r, w, k, v, a, b, state):
    check_contract("wkv7_forward", _layout(r, w, k, v, a, b, state))
    return empty(v), empty(state)


@torch.library.register_fake("drwkv::wkv7_backward")
def _backward_fake(r, w, k, v, a, b, state, grad_y, grad_state):
    layout = with_grads(_layout(r, w, k, v, a, b, state),
                        {"grad_y": (grad_y, "v"), "grad_state": (grad_state, "state")})
    check_contract("wkv7_backward", layout)
    return tuple(empty(t) for t in (r, w, k, v, a, b, state))


register_backward_op("wkv7_forward", "wkv7_backward")
register_float32_autocast("wkv7_forward", "wkv7_backward")
_forward = kernel("wkv7_forward")


def wkv7(r, w, k, v, a, b, state=None):
    """WKV7. r, w, k, v, a, b: (B,T,H,N); state: (B,H,N,N) or None (zeros). Returns ``(y, final_state)``
    with y shaped like v."""
    named = dict(zip(_TOKEN_INPUTS, (r, w, k, v, a, b)))
    if state is not None:
        named["state"] = state
    dtype = check_tensors("wkv7", named)
    check_rank("wkv7", "r", r, 4, "(B,T,H,N)")
    B, T, H, N = r.shape
    for name in _TOKEN_INPUTS[1:]:
        check_shape("wkv7", name, named[name], (B, T, H, N), "(B,T,H,N) like r")
    if state is None:
        state = r.new_zeros(B, H, N, N, dtype=dtype)
    else:
        check_shape("wkv7", "state", state, (B, H, N, N), "(B,H,N,N)")
    return run_upcast(_forward, dtype, (r, w, k, v, a, b, state))
