"""drwkv's custom ops: C++ kernels (csrc/<op>/) registered as ``torch.ops.drwkv.*``, one folder per op.

Each op's folder, ``drwkv/ops/<op>/``, holds its Python side: ``op.py`` (the public wrapper, which checks
arguments so that bad input gets a clear ``ValueError``/``TypeError`` naming the op and the argument, the
fake kernel that checks the same contract for tracing, the autograd registration and the float32
autocast rule) and ``reference.py`` (its definition in plain PyTorch, what the kernel is tested against).
Importing this package registers every op; ``torch.library.opcheck`` passes on each and
``torch.compile(fullgraph=True)`` traces through them.

    y, s = wkv4(k, v, w, u, state=None)      # k, v: (B,T,C)      w, u: (C,)    state: (B,3,C)
    y, s = wkv5(r, k, v, w, u, state=None)   # r, k, v: (B,T,H,N) w, u: (H,N)   state: (B,H,N,N)
    y, s = wkv6(r, k, v, w, u, state=None)   # as wkv5, but w: (B,T,H,N)
    y, s = wkv7(r, w, k, v, a, b, state=None)  # r, w, k, v, a, b: (B,T,H,N)  state: (B,H,N,N)
    out = token_mix(x, prev, mix, lora=None)            # (n,B,T,C): every projection's token-shift input
    out = group_norm_gate(y, g, weight, bias, groups, eps)  # GroupNorm(y) * silu(g), y, g: (M,C)

``w`` is the raw decay parameter: each step multiplies the state by ``exp(-exp(w))``. float16 and
bfloat16 inputs are computed in float32 and the results cast back. Under CPU autocast the inputs may be
of mixed dtypes (bf16 projections, float32 parameters): each op's autocast rule runs it in float32 and
returns float32 (``drwkv.mixed_precision``). The fused recurrent step of a whole model is
``drwkv.ops.rwkv_step``.

``drwkv.ops.wkv4`` (and wkv5, wkv6, token_mix) is the op's function, not its folder: reach an op's modules
with a from-import, ``from drwkv.ops.wkv4 import reference``.
"""
from drwkv.ops.wkv4 import wkv4, wkv4_initial_state
from drwkv.ops.wkv5 import wkv5
from drwkv.ops.wkv6 import wkv6
from drwkv.ops.wkv7 import wkv7
from drwkv.ops.token_mix import token_mix, token_shift
from drwkv.ops.norm_gate import group_norm_gate
from drwkv.ops.rwkv_step import FusedStep, fused_step_unavailable, packing_order

__all__ = ["wkv4", "wkv4_initial_state", "wkv5", "wkv6", "wkv7", "token_mix", "token_shift", "group_norm_gate",
           "FusedStep", "fused_step_unavailable", "packing_order"]
