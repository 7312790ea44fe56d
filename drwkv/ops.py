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


# Fake kernels: the output shapes and dtypes of each op, after checking the contract the C++ kernels
# check (csrc/wkv4.cpp, csrc/wkv6.cpp), so tracing (torch.compile, opcheck) refuses what the kernels refuse.
def _check_contract(op: str, expected: dict[str, tuple]) -> None:
    """Every tensor has its layout's shape and one kernel dtype (``expected``: name -> (tensor, shape))."""
    first = next(iter(expected.values()))[0]
    for name, (t, shape) in expected.items():
        bad_shape = lambda: f"{op}: {name} must have shape {shape}, got {tuple(t.shape)}"  # noqa: E731
        torch._check(t.dtype in _KERNEL_DTYPES, lambda: f"{op}: {name} must be float32 or float64, got {t.dtype}")
        torch._check(t.dtype == first.dtype, lambda: f"{op}: {name} has dtype {t.dtype}, not {first.dtype}")
        torch._check(t.dim() == len(shape), bad_shape)
        for size, want in zip(t.shape, shape):  # one check per size, so dynamic shapes get runtime asserts
            torch._check(size == want, bad_shape)


def _empty(t: torch.Tensor) -> torch.Tensor:
    return torch.empty_like(t, memory_format=torch.contiguous_format)


def _wkv4_layout(k, v, w, u, state) -> dict[str, tuple]:
    torch._check(k.dim() == 3, lambda: f"wkv4: k must be (B,T,C), got {tuple(k.shape)}")
    B, T, C = k.shape
    return {"k": (k, (B, T, C)), "v": (v, (B, T, C)), "w": (w, (C,)), "u": (u, (C,)),
            "state": (state, (B, 3, C))}


def _matrix_layout(op, r, k, v, w, u, state, w_per_token: bool) -> dict[str, tuple]:
    torch._check(r.dim() == 4, lambda: f"{op}: r must be (B,T,H,N), got {tuple(r.shape)}")
    B, T, H, N = r.shape
    return {"r": (r, (B, T, H, N)), "k": (k, (B, T, H, N)), "v": (v, (B, T, H, N)),
            "w": (w, (B, T, H, N) if w_per_token else (H, N)), "u": (u, (H, N)),
            "state": (state, (B, H, N, N))}


def _with_grads(layout: dict[str, tuple], grad_y, grad_state, y_like: str) -> dict[str, tuple]:
    """The backward's contract: the forward's inputs, grad_y shaped like y (like ``y_like``), grad_state
    like state."""
    return {**layout, "grad_y": (grad_y, layout[y_like][1]), "grad_state": (grad_state, layout["state"][1])}


@torch.library.register_fake("drwkv::wkv4_forward")
def _wkv4_forward_fake(k, v, w, u, state):
    _check_contract("wkv4_forward", _wkv4_layout(k, v, w, u, state))
    return _empty(v), _empty(state)


@torch.library.register_fake("drwkv::wkv4_backward")
def _wkv4_backward_fake(k, v, w, u, state, grad_y, grad_state):
    _check_contract("wkv4_backward", _with_grads(_wkv4_layout(k, v, w, u, state), grad_y, grad_state, "v"))
    return tuple(_empty(t) for t in (k, v, w, u, state))


def _register_matrix_fakes(name: str, w_per_token: bool) -> None:
    @torch.library.register_fake(f"drwkv::{name}_forward")
    def forward_fake(r, k, v, w, u, state):
        _check_contract(f"{name}_forward", _matrix_layout(name, r, k, v, w, u, state, w_per_token))
        return _empty(v), _empty(state)

    @torch.library.register_fake(f"drwkv::{name}_backward")
    def backward_fake(r, k, v, w, u, state, grad_y, grad_state):
        layout = _matrix_layout(name, r, k, v, w, u, state, w_per_token)
        _check_contract(f"{name}_backward", _with_grads(layout, grad_y, grad_state, "v"))
        return tuple(_empty(t) for t in (r, k, v, w, u, state))


_register_matrix_fakes("wkv5", w_per_token=False)
_register_matrix_fakes("wkv6", w_per_token=True)


for _name in ("wkv4", "wkv5", "wkv6"):
    torch.library.register_autograd(f"drwkv::{_name}_forward",
                                    _make_backward(getattr(torch.ops.drwkv, f"{_name}_backward").default),
                                    setup_context=_setup_context)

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

