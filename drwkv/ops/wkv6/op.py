"""WKV6 (matrix state per head, data-dependent decay) over ``torch.ops.drwkv.wkv6_forward/backward``
(csrc/wkv6/).

    y, s = wkv6(r, k, v, w, u, state=None)   # r, k, v, w: (B,T,H,N)   u: (H,N)   state: (B,H,N,N)

``w`` is the raw decay: each step multiplies the state's rows by ``exp(-exp(w_t))``. float16 and
bfloat16 inputs are computed in float32 and the results cast back; under CPU autocast the inputs may be
of mixed dtypes and the op runs in float32 (its autocast rule).
"""
from __future__ import annotations

from drwkv.ops._contract import run_upcast
from drwkv.ops._registration import kernel
from drwkv.ops.wkv6.matrix_state import check_matrix_state_args, register_matrix_state_op

__all__ = ["wkv6"]

register_matrix_state_op("wkv6", w_per_token=True)
_forward = kernel("wkv6_forward")


def wkv6(r, k, v, w, u, state=None):
    """WKV6 (data-dependent decay). As :func:`drwkv.ops.wkv5` but w: (B,T,H,N). Returns ``(y, final_state)``."""
    dtype, state = check_matrix_state_args("wkv6", r, k, v, w, u, state, w_per_token=True)
    return run_upcast(_forward, dtype, (r, k, v, w, u, state))
