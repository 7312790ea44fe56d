"""The contract of the matrix-state WKV ops, WKV5 and WKV6 (one C++ kernel, csrc/wkv6/kernel.h): argument
checks of the wrappers, and fake and autograd registration. The two differ only in the decay w: one
(H,N) vector for every step (v5) or one per token, (B,T,H,N) (v6).
"""
from __future__ import annotations

import torch

from drwkv.ops._contract import (check_contract, check_rank, check_rank_of, check_shape, check_tensors, empty,
                                 with_grads)
from drwkv.ops._registration import register_backward_op, register_float32_autocast


def _layout(op, r, k, v, w, u, state, w_per_token: bool) -> dict[str, tuple]:
    """The contract the C++ kernel checks (csrc/wkv6/driver.h): every input's shape from r's."""
    check_rank_of(op, "r", r, 4, "(B,T,H,N)")
    B, T, H, N = r.shape
    return {"r": (r, (B, T, H, N)), "k": (k, (B, T, H, N)), "v": (v, (B, T, H, N)),
            "w": (w, (B, T, H, N) if w_per_token else (H, N)), "u": (u, (H, N)),
            "state": (state, (B, H, N, N))}


def register_matrix_state_op(name: str, w_per_token: bool) -> None:
    """Fake kernels, autograd and the autocast rule of ``drwkv::<name>_forward`` / ``_backward``."""
    @torch.library.register_fake(f"drwkv::{name}_forward")
    def forward_fake(r, k, v, w, u, state):
        check_contract(f"{name}_forward", _layout(name, r, k, v, w, u, state, w_per_token))
        return empty(v), empty(state)

    @torch.library.register_fake(f"drwkv::{name}_backward")
    def backward_fake(r, k, v, w, u, state, grad_y, grad_state):
        layout = with_grads(_layout(name, r, k, v, w, u, state, w_per_token),
                            {"grad_y": (grad_y, "v"), "grad_state": (grad_state, "state")})
        check_contract(f"{name}_backward", layout)
        return tuple(empty(t) for t in (r, k, v, w, u, state))

    register_backward_op(f"{name}_forward", f"{name}_backward")
    register_float32_autocast(f"{name}_forward", f"{name}_backward")


def check_matrix_state_args(op, r, k, v, w, u, state, w_per_token: bool):
    """The wrapper's checks; returns (compute dtype, state), a zero state when ``state`` is None."""
    named = {"r": r, "k": k, "v": v, "w": w, "u": u}
    if state is not None:
        named["state"] = state
    dtype = check_tensors(op, named)
    check_rank(op, "r", r, 4, "(B,T,H,N)")
    B, T, H, N = r.shape
    for name, t in (("k", k), ("v", v)):
        check_shape(op, name, t, (B, T, H, N), "(B,T,H,N) like r")
    if w_per_token:
        check_shape(op, "w", w, (B, T, H, N), "(B,T,H,N) like r")
    else:
        check_shape(op, "w", w, (H, N), "(H,N)")
    check_shape(op, "u", u, (H, N), "(H,N)")
    if state is None:
        state = r.new_zeros(B, H, N, N, dtype=dtype)
    else:
        check_shape(op, "state", state, (B, H, N, N), "(B,H,N,N)")
    return dtype, state
