"""The RWKV token-shift mix as one fused op: ``token_mix(x, prev, mix, lora=None)``.

Every RWKV projection reads ``lerp(x_{t-1}, x_t, weight)``, with one weight per projection: a static
per-channel ``mix`` (n, C) or, in v6, ``mix - lora`` with a data-dependent ``lora`` (n, B, T, C). This
computes all n at once from x (B,T,C) and ``prev`` (B,C), the token before x[:, 0] (None = zeros), and
returns (n, B, T, C), ready for a batched matmul. Its C++ backward (csrc/token_mix.cpp) makes one pass
over the output gradient; the unfused autograd graph made several over (n,B,T,C) tensors, which at the
training shapes cost more than the projections themselves.
"""
from __future__ import annotations

import torch

from drwkv import _extension  # noqa: F401  (loads the C++ library, which defines torch.ops.drwkv)
from drwkv.mixed_precision import autocast_enabled

__all__ = ["token_mix", "token_shift"]

_KERNEL_DTYPES = (torch.float32, torch.float64)

_forward = torch.ops.drwkv.token_mix_forward.default
_backward = torch.ops.drwkv.token_mix_backward.default


@torch.library.register_fake("drwkv::token_mix_forward")
def _fake_forward(x, prev, mix, lora):
    return x.new_empty((mix.shape[0], *x.shape))


@torch.library.register_fake("drwkv::token_mix_backward")
def _fake_backward(x, prev, mix, lora, grad_out):
    grad_lora = torch.empty_like(lora) if lora is not None else x.new_empty((0,))
    return torch.empty_like(x), torch.empty_like(prev), torch.empty_like(mix), grad_lora


def _setup_context(ctx, inputs, output):
    x, prev, mix, lora = inputs
    ctx.save_for_backward(x, prev, mix, *(() if lora is None else (lora,)))  # lora may be None


def _autograd_backward(ctx, grad_out):
    x, prev, mix, *lora = ctx.saved_tensors
    lora = lora[0] if lora else None
    grad_x, grad_prev, grad_mix, grad_lora = _backward(x, prev, mix, lora, grad_out)
    return grad_x, grad_prev, grad_mix, grad_lora if lora is not None else None


torch.library.register_autograd("drwkv::token_mix_forward", _autograd_backward, setup_context=_setup_context)


def token_shift(x: torch.Tensor, prev: torch.Tensor | None) -> torch.Tensor:
    """The previous token's input at every position, (B,T,C): x shifted one token back, ``prev`` (B,C)
    first (None = zeros)."""
    first = x.new_zeros(x.shape[0], 1, x.shape[2]) if prev is None else prev.unsqueeze(1)
    return torch.cat([first, x[:, :-1]], dim=1)


def token_mix(x: torch.Tensor, prev: torch.Tensor | None, mix: torch.Tensor,
              lora: torch.Tensor | None = None) -> torch.Tensor:
    """``s + (x - s) * (mix - lora)`` with s = x shifted one token back (``prev`` first): (n, B, T, C)."""
    B, T, C = x.shape
    if prev is None:
        prev = x.new_zeros(B, C)
    if mix.dim() != 2:
        mix = mix.reshape(-1, C)
    if x.device.type == "cpu" and (x.dtype in _KERNEL_DTYPES or autocast_enabled()):
        # Under autocast the op's rule casts every input to float32 (drwkv.mixed_precision).
        return _forward(x, prev, mix, lora)
    # Other dtypes and devices: the same function from plain torch ops (slower, autograd's backward).
    s = token_shift(x, prev)
    weight = mix.view(-1, 1, 1, C) if lora is None else mix.view(-1, 1, 1, C) - lora
    return s + (x - s) * weight
