"""The public WKV operators: thin wrappers over ``torch.ops.drwkv.*``.

The C++ kernels (csrc/) define and implement the ops; this module checks arguments (so bad input gets a
clear ``ValueError``/``TypeError`` naming the op and the argument instead of a crash), supplies the zero
initial state, and registers autograd and fake (meta) kernels so that ``torch.library.opcheck`` passes
and ``torch.compile(fullgraph=True)`` traces through the ops.

    y, s = wkv4(k, v, w, u, state=None)      # k, v: (B,T,C)      w, u: (C,)    state: (B,3,C)
    y, s = wkv5(r, k, v, w, u, state=None)   # r, k, v: (B,T,H,N) w, u: (H,N)   state: (B,H,N,N)
    y, s = wkv6(r, k, v, w, u, state=None)   # as wkv5, but w: (B,T,H,N)

``w`` is the raw decay parameter: each step multiplies the state by ``exp(-exp(w))``.
float16 and bfloat16 inputs are computed in float32 and the results cast back. Under CPU autocast the
inputs may be of mixed dtypes (bf16 projections, float32 parameters): the ops' autocast rule
(``drwkv.mixed_precision``) runs them in float32 and returns float32.
"""
from __future__ import annotations

import torch

from drwkv import _extension  # noqa: F401  (loads the C++ library, which defines torch.ops.drwkv)
from drwkv.mixed_precision import autocast_enabled
from drwkv.reference import wkv4_initial_state

__all__ = ["wkv4", "wkv5", "wkv6", "wkv4_initial_state"]

_KERNEL_DTYPES = (torch.float32, torch.float64)
_UPCAST_DTYPES = (torch.float16, torch.bfloat16)


# ----------------------------------------------------------------------------------------------------
# Argument checks, shared by the three ops
# ----------------------------------------------------------------------------------------------------
def _check_tensors(op: str, named: dict) -> torch.dtype:
    """Every argument is a CPU floating tensor of one dtype; returns that dtype. Under autocast, float32,
    float16 and bfloat16 may be mixed (the autocast rule casts them all to float32, which is returned)."""
    mixed = autocast_enabled() and not all(t.dtype == torch.float64 for t in named.values()
                                           if isinstance(t, torch.Tensor))
    dtype = None
    for name, t in named.items():
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{op}: {name} must be a torch.Tensor, got {type(t).__name__}")
        if t.device.type != "cpu":
            raise ValueError(f"{op}: {name} must be a CPU tensor (drwkv has CPU kernels only), got {t.device}")
        if t.layout != torch.strided:  # sparse or mkldnn tensors would reach no kernel at all
            raise TypeError(f"{op}: {name} must be a dense (strided) tensor, got layout {t.layout}")
        if t.dtype not in _KERNEL_DTYPES and t.dtype not in _UPCAST_DTYPES:
            raise TypeError(
                f"{op}: {name} must be float32, float64, float16 or bfloat16, got {t.dtype}"
            )
        if mixed and t.dtype != torch.float64:
            dtype = torch.float32
        elif dtype is None:
            dtype = t.dtype
        elif t.dtype != dtype:
            first = next(iter(named))
            raise TypeError(f"{op}: {name} has dtype {t.dtype} but {first} has {dtype}; all must match")
    return dtype


def _check_shape(op: str, name: str, t: torch.Tensor, expected: tuple, layout: str) -> None:
    if tuple(t.shape) != expected:
        raise ValueError(f"{op}: {name} must be {layout} = {expected}, got {tuple(t.shape)}")


def _check_rank(op: str, name: str, t: torch.Tensor, rank: int, layout: str) -> None:
    if t.dim() != rank:
        raise ValueError(f"{op}: {name} must be {layout}, got {tuple(t.shape)}")


# ----------------------------------------------------------------------------------------------------
# Autograd and fake kernels
# ----------------------------------------------------------------------------------------------------
def _setup_context(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _make_backward(backward_op):
    def backward(ctx, grad_y, grad_state):
        return backward_op(*ctx.saved_tensors, grad_y, grad_state)

    return backward


def _fake_forward(*args):
    v, state = args[-4], args[-1]  # (k, v, w, u, state) or (r, k, v, w, u, state)
    return torch.empty_like(v, memory_format=torch.contiguous_format), torch.empty_like(
        state, memory_format=torch.contiguous_format
    )


def _fake_backward(*args):
    inputs = args[:-2]  # the forward's inputs, followed by grad_y and grad_state
    return tuple(torch.empty_like(t, memory_format=torch.contiguous_format) for t in inputs)


for _name in ("wkv4", "wkv5", "wkv6"):
    _fwd = f"drwkv::{_name}_forward"
    _bwd = f"drwkv::{_name}_backward"
    torch.library.register_fake(_fwd)(_fake_forward)
    torch.library.register_fake(_bwd)(_fake_backward)
    torch.library.register_autograd(
        _fwd, _make_backward(getattr(torch.ops.drwkv, f"{_name}_backward").default), setup_context=_setup_context
    )

_wkv4_forward = torch.ops.drwkv.wkv4_forward.default
_wkv5_forward = torch.ops.drwkv.wkv5_forward.default
_wkv6_forward = torch.ops.drwkv.wkv6_forward.default


def _run(forward_op, dtype, args):
    """Call the kernel; half precisions are computed in float32 (the kernels accumulate in float32)."""
    if dtype in _UPCAST_DTYPES:
        y, s = forward_op(*(a.float() for a in args))
        return y.to(dtype), s.to(dtype)
    return forward_op(*args)


# ----------------------------------------------------------------------------------------------------
# Public ops
# ----------------------------------------------------------------------------------------------------
def wkv4(k, v, w, u, state=None):
    """WKV4 (channel-wise). k, v: (B,T,C); w, u: (C,); state: (B,3,C) = (aa, bb, pp) or None.

    Returns ``(y, final_state)`` with y of shape (B,T,C).
    """
    op = "wkv4"
    named = {"k": k, "v": v, "w": w, "u": u}
    if state is not None:
        named["state"] = state
    dtype = _check_tensors(op, named)
    _check_rank(op, "k", k, 3, "(B,T,C)")
    B, T, C = k.shape
    _check_shape(op, "v", v, (B, T, C), "(B,T,C) like k")
    _check_shape(op, "w", w, (C,), "(C,)")
    _check_shape(op, "u", u, (C,), "(C,)")
    if state is None:
        state = wkv4_initial_state(B, C, dtype, k.device)
    else:
        _check_shape(op, "state", state, (B, 3, C), "(B,3,C)")
    return _run(_wkv4_forward, dtype, (k, v, w, u, state))


def _check_matrix_op(op, r, k, v, w, u, state, w_per_token):
    named = {"r": r, "k": k, "v": v, "w": w, "u": u}
    if state is not None:
        named["state"] = state
    dtype = _check_tensors(op, named)
    _check_rank(op, "r", r, 4, "(B,T,H,N)")
    B, T, H, N = r.shape
    for name, t in (("k", k), ("v", v)):
        _check_shape(op, name, t, (B, T, H, N), "(B,T,H,N) like r")
    if w_per_token:
        _check_shape(op, "w", w, (B, T, H, N), "(B,T,H,N) like r")
    else:
        _check_shape(op, "w", w, (H, N), "(H,N)")
    _check_shape(op, "u", u, (H, N), "(H,N)")
    if state is None:
        state = r.new_zeros(B, H, N, N, dtype=dtype)
    else:
        _check_shape(op, "state", state, (B, H, N, N), "(B,H,N,N)")
    return dtype, state


def wkv5(r, k, v, w, u, state=None):
    """WKV5 (matrix state per head). r, k, v: (B,T,H,N); w, u: (H,N); state: (B,H,N,N) or None.

    The state's first index is the key index. Returns ``(y, final_state)``.
    """
    dtype, state = _check_matrix_op("wkv5", r, k, v, w, u, state, w_per_token=False)
    return _run(_wkv5_forward, dtype, (r, k, v, w, u, state))


def wkv6(r, k, v, w, u, state=None):
    """WKV6 (data-dependent decay). As :func:`wkv5` but w: (B,T,H,N). Returns ``(y, final_state)``."""
    dtype, state = _check_matrix_op("wkv6", r, k, v, w, u, state, w_per_token=True)
    return _run(_wkv6_forward, dtype, (r, k, v, w, u, state))

