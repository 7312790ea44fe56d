"""What every op's Python side shares: the dtypes the C++ kernels take, the wrappers' argument checks
(a clear ``ValueError``/``TypeError`` naming the op and the argument, before any kernel runs), and the
fake kernels' contract check (the same rules as ``torch._check``, so tracing refuses what a kernel refuses).
"""
from __future__ import annotations

import torch

from drwkv.mixed_precision import autocast_enabled

# The kernels compute in these dtypes; the wrappers compute the half precisions in float32.
KERNEL_DTYPES = (torch.float32, torch.float64)
UPCAST_DTYPES = (torch.float16, torch.bfloat16)


# ----------------------------------------------------------------------------------------------------
# Eager argument checks (the public wrappers)
# ----------------------------------------------------------------------------------------------------
def check_tensors(op: str, named: dict) -> torch.dtype:
    """Every argument is a dense CPU floating tensor of one dtype; returns that dtype. Under autocast,
    float32, float16 and bfloat16 may be mixed (the autocast rule casts them all to float32, which is
    returned)."""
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
        if t.dtype not in KERNEL_DTYPES and t.dtype not in UPCAST_DTYPES:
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


def check_shape(op: str, name: str, t: torch.Tensor, expected: tuple, layout: str) -> None:
    if tuple(t.shape) != expected:
        raise ValueError(f"{op}: {name} must be {layout} = {expected}, got {tuple(t.shape)}")


def check_rank(op: str, name: str, t: torch.Tensor, rank: int, layout: str) -> None:
    if t.dim() != rank:
        raise ValueError(f"{op}: {name} must be {layout}, got {tuple(t.shape)}")


def run_upcast(forward_op, dtype: torch.dtype, args) -> tuple:
    """Calls a kernel returning (y, state); half precisions are computed in float32 (the kernels
    accumulate in float32) and the results cast back."""
    if dtype in UPCAST_DTYPES:
        y, s = forward_op(*(a.float() for a in args))
        return y.to(dtype), s.to(dtype)
    return forward_op(*args)


# ----------------------------------------------------------------------------------------------------
# Fake (meta) kernels
# ----------------------------------------------------------------------------------------------------
def check_contract(op: str, expected: dict[str, tuple]) -> None:
    """Every tensor has its layout's shape and one kernel dtype (``expected``: name -> (tensor, shape)).
    A tensor given as None (an optional argument left out) is skipped."""
    present = {name: pair for name, pair in expected.items() if pair[0] is not None}
    first = next(iter(present.values()))[0]
    for name, (t, shape) in present.items():
        bad_shape = lambda: f"{op}: {name} must have shape {shape}, got {tuple(t.shape)}"  # noqa: E731
        torch._check(t.dtype in KERNEL_DTYPES, lambda: f"{op}: {name} must be float32 or float64, got {t.dtype}")
        torch._check(t.dtype == first.dtype, lambda: f"{op}: {name} has dtype {t.dtype}, not {first.dtype}")
        torch._check(t.dim() == len(shape), bad_shape)
        for size, want in zip(t.shape, shape):  # one check per size, so dynamic shapes get runtime asserts
            torch._check(size == want, bad_shape)


def check_rank_of(op: str, name: str, t: torch.Tensor, rank: int, layout: str) -> None:
    """A fake kernel's first check: the tensor its layout's sizes are read from has the right rank."""
    torch._check(t.dim() == rank, lambda: f"{op}: {name} must be {layout}, got {tuple(t.shape)}")


def with_grads(layout: dict[str, tuple], grads: dict[str, tuple]) -> dict[str, tuple]:
    """A backward's contract: the forward's inputs, then each gradient shaped like the output it belongs
    to (``grads``: gradient name -> (tensor, name of the input whose shape the output has))."""
    return {**layout, **{name: (t, layout[like][1]) for name, (t, like) in grads.items()}}


def empty(t: torch.Tensor) -> torch.Tensor:
    """A contiguous result shaped like ``t`` (the kernels return contiguous tensors)."""
    return torch.empty_like(t, memory_format=torch.contiguous_format)
