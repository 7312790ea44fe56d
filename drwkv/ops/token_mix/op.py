"""The RWKV token-shift mix as one fused op: ``token_mix(x, prev, mix, lora=None)``.

Every RWKV projection reads ``lerp(x_{t-1}, x_t, weight)``, with one weight per projection: a static
per-channel ``mix`` (n, C) or, in v6, ``mix - lora`` with a data-dependent ``lora`` (n, B, T, C). This
computes all n at once from x (B,T,C) and ``prev`` (B,C), the token before x[:, 0] (None = zeros), and
returns (n, B, T, C), ready for a batched matmul. Its C++ backward (csrc/token_mix/) makes one pass
over the output gradient; the unfused autograd graph made several over (n,B,T,C) tensors, which at the
training shapes cost more than the projections themselves. Under CPU autocast it runs in float32.
``token_mix_backward_inplace`` is that backward with a lora, writing the lora gradient over a float32
or float64 ``grad_out`` (drwkv.models.recomputed calls it, to hold one (n,B,T,C) tensor fewer).
"""
from __future__ import annotations

import torch

from drwkv.mixed_precision import autocast_enabled
from drwkv.ops._contract import KERNEL_DTYPES, check_contract, check_rank_of
from drwkv.ops._registration import kernel, register_float32_autocast
from drwkv.ops.token_mix import reference
from drwkv.ops.token_mix.reference import token_shift

__all__ = ["token_mix", "token_shift"]


def _layout(op, x, prev, mix, lora) -> dict[str, tuple]:
    """The contract the C++ kernel checks (csrc/token_mix/token_mix.cpp): shapes from x's and mix's."""
    check_rank_of(op, "x", x, 3, "(B,T,C)")
    check_rank_of(op, "mix", mix, 2, "(n,C)")
    B, T, C = x.shape
    n = mix.shape[0]
    return {"x": (x, (B, T, C)), "prev": (prev, (B, C)), "mix": (mix, (n, C)), "lora": (lora, (n, B, T, C))}


@torch.library.register_fake("drwkv::token_mix_forward")
def _forward_fake(x, prev, mix, lora):
    check_contract("token_mix_forward", _layout("token_mix_forward", x, prev, mix, lora))
    return x.new_empty((mix.shape[0], *x.shape))


@torch.library.register_fake("drwkv::token_mix_backward")
def _backward_fake(x, prev, mix, lora, grad_out):
    layout = _layout("token_mix_backward", x, prev, mix, lora)
    check_contract("token_mix_backward", {**layout, "grad_out": (grad_out, layout["lora"][1])})
    grad_lora = torch.empty_like(lora) if lora is not None else x.new_empty((0,))
    return torch.empty_like(x), torch.empty_like(prev), torch.empty_like(mix), grad_lora


@torch.library.register_fake("drwkv::token_mix_backward_inplace")
def _backward_inplace_fake(x, prev, mix, lora, grad_out):
    layout = _layout("token_mix_backward_inplace", x, prev, mix, lora)
    check_contract("token_mix_backward_inplace", {**layout, "grad_out": (grad_out, layout["lora"][1])})
    return torch.empty_like(x), torch.empty_like(prev), torch.empty_like(mix)


def _setup_context(ctx, inputs, output):
    x, prev, mix, lora = inputs
    ctx.save_for_backward(x, prev, mix, *(() if lora is None else (lora,)))  # lora may be None


def _autograd_backward(ctx, grad_out):
    x, prev, mix, *lora = ctx.saved_tensors
    lora = lora[0] if lora else None
    grad_x, grad_prev, grad_mix, grad_lora = _backward(x, prev, mix, lora, grad_out)
    return grad_x, grad_prev, grad_mix, grad_lora if lora is not None else None


_forward = kernel("token_mix_forward")
_backward = kernel("token_mix_backward")
torch.library.register_autograd("drwkv::token_mix_forward", _autograd_backward, setup_context=_setup_context)
register_float32_autocast("token_mix_forward", "token_mix_backward", "token_mix_backward_inplace")


def token_mix(x: torch.Tensor, prev: torch.Tensor | None, mix: torch.Tensor,
              lora: torch.Tensor | None = None) -> torch.Tensor:
    """``s + (x - s) * (mix - lora)`` with s = x shifted one token back (``prev`` first): (n, B, T, C)."""
    B, T, C = x.shape
    if prev is None:
        prev = x.new_zeros(B, C)
    if mix.dim() != 2:
        mix = mix.reshape(-1, C)
    if x.device.type == "cpu" and (x.dtype in KERNEL_DTYPES or autocast_enabled()):
        # Under autocast the op's rule casts every input to float32.
        return _forward(x, prev, mix, lora)
    # Other dtypes and devices: the same function from plain torch ops (slower, autograd's backward).
    return reference.token_mix(x, prev, mix, lora)
