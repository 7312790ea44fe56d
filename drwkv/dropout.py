"""The RWKV blocks' residual dropout as one fused op: ``residual_dropout(x, out, p, training)`` = x + dropout(out).

torch's dropout draws a Bernoulli tensor (at the training shapes about as slow as all the rest of a
block's elementwise work), multiplies by it, keeps it for the backward, and the residual add is one more
pass. The C++ op (csrc/dropout.cpp) makes one pass: element i of ``out`` is kept where a counter-based
hash of (seed, i) is at least p, and scaled by 1 / (1 - p). The backward recomputes the mask from the
seed, so nothing is stored. The seed is drawn from torch's default generator, so ``torch.manual_seed``
makes runs repeatable; the masks are not those ``nn.Dropout`` would draw with that seed, but they have
its distribution (independent keeps with probability 1 - p, same scale). Under CPU autocast the op runs
in float32 (its inputs are cast), which is the dtype x + out would promote to.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from drwkv import _extension  # noqa: F401  (loads the C++ library, which defines torch.ops.drwkv)
from drwkv.mixed_precision import autocast_enabled

__all__ = ["residual_dropout"]

_KERNEL_DTYPES = (torch.float32, torch.float64)

_forward = torch.ops.drwkv.residual_dropout_forward.default
_backward = torch.ops.drwkv.residual_dropout_backward.default

for _op in ("residual_dropout_forward", "residual_dropout_backward"):
    torch.library.register_autocast(f"drwkv::{_op}", "cpu", torch.float32)


@torch.library.register_fake("drwkv::residual_dropout_forward")
def _fake_forward(x, out, p, seed):
    torch._check(out.shape == x.shape, lambda: "residual_dropout: out must have x's shape")
    return torch.empty_like(x, memory_format=torch.contiguous_format)


@torch.library.register_fake("drwkv::residual_dropout_backward")
def _fake_backward(grad, p, seed):
    return torch.empty_like(grad, memory_format=torch.contiguous_format)


def _setup_context(ctx, inputs, output):
    _, _, ctx.p, ctx.seed = inputs


def _autograd_backward(ctx, grad):
    return grad, _backward(grad, ctx.p, ctx.seed), None, None


torch.library.register_autograd("drwkv::residual_dropout_forward", _autograd_backward, setup_context=_setup_context)


def new_seed() -> int:
    """A seed for one mask, from torch's default generator."""
    return int(torch.randint(-(2**62), 2**62, (), dtype=torch.int64))


def residual_dropout(x: torch.Tensor, out: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """``x + F.dropout(out, p, training)``, fused on CPU for float32/float64 (and under autocast)."""
    if not training or p == 0.0:
        return x + out
    if x.device.type == "cpu" and out.device == x.device and (
            (x.dtype in _KERNEL_DTYPES and out.dtype == x.dtype) or autocast_enabled()):
        return _forward(x, out, p, new_seed())
    return x + F.dropout(out, p, training)
