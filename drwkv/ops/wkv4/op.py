"""WKV4 (channel-wise RWKV-4 time mixing) over ``torch.ops.drwkv.wkv4_forward/backward`` (csrc/wkv4/).

    y, s = wkv4(k, v, w, u, state=None)      # k, v: (B,T,C)   w, u: (C,)   state: (B,3,C) = (aa, bb, pp)

``w`` is the raw decay parameter: each step multiplies the state by ``exp(-exp(w))``. float16 and
bfloat16 inputs are computed in float32 and the results cast back; under CPU autocast the inputs may be
of mixed dtypes and the op runs in float32 (its autocast rule).
"""
from __future__ import annotations

import torch

from drwkv.ops._contract import (check_contract, check_rank, check_rank_of, check_shape, check_tensors, empty,
                                 run_upcast, with_grads)
from drwkv.ops._registration import kernel, register_backward_op, register_float32_autocast
from drwkv.ops.wkv4.reference import wkv4_initial_state

__all__ = ["wkv4", "wkv4_initial_state"]


def _layout(k, v, w, u, state) -> dict[str, tuple]:
    """The contract the C++ kernel checks (csrc/wkv4/wkv4.cpp): every input's shape from k's."""
    check_rank_of("wkv4", "k", k, 3, "(B,T,C)")
    B, T, C = k.shape
    return {"k": (k, (B, T, C)), "v": (v, (B, T, C)), "w": (w, (C,)), "u": (u, (C,)),
            "state": (state, (B, 3, C))}


@torch.library.register_fake("drwkv::wkv4_forward")
def _forward_fake(k, v, w, u, state):
    check_contract("wkv4_forward", _layout(k, v, w, u, state))
    return empty(v), empty(state)


@torch.library.register_fake("drwkv::wkv4_backward")
def _backward_fake(k, v, w, u, state, grad_y, grad_state):
    layout = with_grads(_layout(k, v, w, u, state), {"grad_y": (grad_y, "v"), "grad_state": (grad_state, "state")})
    check_contract("wkv4_backward", layout)
    return tuple(empty(t) for t in (k, v, w, u, state))


register_backward_op("wkv4_forward", "wkv4_backward")
register_float32_autocast("wkv4_forward", "wkv4_backward")
_forward = kernel("wkv4_forward")


def wkv4(k, v, w, u, state=None):
    """WKV4 (channel-wise). k, v: (B,T,C); w, u: (C,); state: (B,3,C) = (aa, bb, pp) or None.

    Returns ``(y, final_state)`` with y of shape (B,T,C).
    """
    op = "wkv4"
    named = {"k": k, "v": v, "w": w, "u": u}
    if state is not None:
        named["state"] = state
    dtype = check_tensors(op, named)
    check_rank(op, "k", k, 3, "(B,T,C)")
    B, T, C = k.shape
    check_shape(op, "v", v, (B, T, C), "(B,T,C) like k")
    check_shape(op, "w", w, (C,), "(C,)")
    check_shape(op, "u", u, (C,), "(C,)")
    if state is None:
        state = wkv4_initial_state(B, C, dtype, k.device)
    else:
        check_shape(op, "state", state, (B, 3, C), "(B,3,C)")
    return run_upcast(_forward, dtype, (k, v, w, u, state))
