"""WKV5 (matrix state per head) over ``torch.ops.drwkv.wkv5_forward/backward`` (csrc/wkv5/, on the
matrix-state kernel of csrc/wkv6/).

    y, s = wkv5(r, k, v, w, u, state=None)   # r, k, v: (B,T,H,N)   w, u: (H,N)   state: (B,H,N,N)

``w`` is the raw decay: each step multiplies the state's rows by ``exp(-exp(w))``. float16 and bfloat16
inputs are computed in float32 and the results cast back; under CPU autocast the inputs may be of mixed
dtypes and the op runs in float32 (its autocast rule).
"""
from __future__ import annotations

from drwkv.ops._contract import run_upcast
from drwkv.ops._registration import kernel
from drwkv.ops.wkv6.matrix_state import check_matrix_state_args, register_matrix_state_op

__all__ = ["wkv5"]

register_matrix_state_op("wkv5", w_per_token=False)
_forward = kernel("wkv5_forward")


def wkv5(r, k, v, w, u, state=None):
    """WKV5 (matrix state per head). r, k, v: (B,T,H,N); w, u: (H,N); state: (B,H,N,N) or None.

    The state's first index is the key index. Returns ``(y, final_state)``.
    """
    dtype, state = check_matrix_state_args("wkv5", r, k, v, w, u, state, w_per_token=False)
    return run_upcast(_forward, dtype, (r, k, v, w, u, state))
