"""Autograd functions that redo a cheap elementwise pass in backward instead of saving its output.

At long contexts an RWKV model's training memory is what autograd saves for backward, and the largest
of those tensors, (B*T, hidden) and (n, B*T, C), are each one elementwise pass away from a tensor that is
saved anyway. Each function here saves only that tensor and redoes the pass in backward, beside matrix
products that cost several times more. Their backward makes the calls autograd's own formulas for mm and
bmm make (same operands, same layouts), so values and gradients are bit for bit the plain composition's.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from drwkv.mixed_precision import autocast_enabled
from drwkv.ops._contract import KERNEL_DTYPES
from drwkv.ops.token_mix import token_mix

__all__ = ["ReluSquareLinear", "MixedProjections", "project_token_mix"]


class ReluSquareLinear(torch.autograd.Function):
    """``F.linear(relu(x)^2, weight)`` for x (M, in) and a bias-free weight (out, in), saving relu(x) alone.

    The plain composition saves relu(x) for the square's backward and relu(x)^2 for the matmul's: two
    (M, hidden) tensors, the largest of a channel mix. The backward is relu's square's, 2 relu(x) g, in
    place. Under autocast the forward's F.linear runs in the autocast dtype, as nn.Linear's would; the
    backward casts its operands the same way and the gradients back, as autocast's casts' backward does.
    """

    @staticmethod
    def forward(ctx, x, weight):
        r = torch.relu(x)
        out = F.linear(r * r, weight)
        ctx.save_for_backward(r, weight)
        return out

    @staticmethod
    def backward(ctx, grad):
        r, weight = ctx.saved_tensors
        grad_x = grad_weight = None
        cast = grad.dtype  # the matmul's: autocast's when it ran under autocast, else the weight's
        if ctx.needs_input_grad[1]:
            grad_weight = grad.t().mm((r * r).to(cast)).to(weight.dtype)
        if ctx.needs_input_grad[0]:
            grad_x = grad.mm(weight.to(cast)).to(r.dtype).mul_(r).mul_(2.0)
        return grad_x, grad_weight


class FirstAndRest(torch.autograd.Function):
    """(n, ...) -> (its slice 0, its slices 1..n-1), both views. Slicing twice would give a backward that
    fills a zero tensor of the whole (n, ...) shape for each slice and adds the two; this one writes both
    gradients into one new tensor."""

    @staticmethod
    def forward(ctx, x):
        ctx.shape = x.shape
        return x[0], x[1:]

    @staticmethod
    def backward(ctx, grad_first, grad_rest):
        out = (grad_first if grad_first is not None else grad_rest).new_empty(ctx.shape)
        out[0] = grad_first if grad_first is not None else 0
        out[1:] = grad_rest if grad_rest is not None else 0
        return out


def _mm_weight_grad(mat1: torch.Tensor, weight: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """The gradient of ``weight`` in ``mat1.mm(weight)`` as autograd computes it (a column-major weight,
    such as a transposed Linear weight, takes the transposed product)."""
    if weight.stride(0) == 1 and weight.stride(1) == weight.shape[0]:
        return grad.t().mm(mat1).t()
    return mat1.t().mm(grad)


def _rest_product(mixed: torch.Tensor, split: int, rest: torch.Tensor) -> torch.Tensor:
    """The slices ``split..`` of ``mixed`` (n, M, C) times ``rest``: one mm for a (C, E) weight, else a bmm."""
    return mixed[split].mm(rest) if rest.dim() == 2 else torch.bmm(mixed[split:], rest)


class MixedProjections(torch.autograd.Function):
    """``token_mix(x, prev, mix, lora)`` viewed as (n, M, C) with M = B*T, then its slice 0 times ``first``
    (C, D) and its slices 1..n-1 times ``rest``: (n-1, C, E) in one bmm, or (C, E) for a single remaining
    slice, in one mm. Either may be None (then slice 0 goes to ``rest``, or nothing does); a weight may be
    a transposed Linear weight. Returns (slice 0 @ first or None, the rest's product or None).

    It saves the mix's inputs (x, prev, mix, lora), which the op's own backward needs anyway, and not the
    (n, M, C) mix the matrix products would save: the backward recomputes it in one pass of the op, then
    overwrites it with its gradient and that with the lora's, so it allocates one (n, M, C) block where
    the plain composition's backward allocates two. Float32 and float64 on the CPU outside autocast
    only (``project_token_mix`` chooses).
    """

    @staticmethod
    def forward(ctx, x, prev, mix, lora, first, rest):
        B, T, C = x.shape
        mixed = torch.ops.drwkv.token_mix_forward(x, prev, mix, lora).view(-1, B * T, C)
        split = 0 if first is None else 1
        out_first = None if first is None else mixed[0].mm(first)
        out_rest = None if rest is None else _rest_product(mixed, split, rest)
        ctx.save_for_backward(x, prev, mix, lora, first, rest)
        return out_first, out_rest

    @staticmethod
    def backward(ctx, grad_first, grad_rest):
        x, prev, mix, lora, first, rest = ctx.saved_tensors
        B, T, C = x.shape
        n, split = mix.shape[0], 0 if first is None else 1
        grad_w_first = grad_w_rest = None
        if ctx.needs_input_grad[4] or ctx.needs_input_grad[5]:
            mixed = torch.ops.drwkv.token_mix_forward(x, prev, mix, lora).view(n, B * T, C)
            if first is not None and ctx.needs_input_grad[4]:
                grad_w_first = _mm_weight_grad(mixed[0], first, grad_first)
            if rest is not None and ctx.needs_input_grad[5] and rest.dim() == 2:
                grad_w_rest = _mm_weight_grad(mixed[split], rest, grad_rest)
            elif rest is not None and ctx.needs_input_grad[5]:
                grad_w_rest = mixed[split:].transpose(1, 2).bmm(grad_rest)
            grad_mixed = mixed  # the mix is not needed any more: its gradient overwrites it
        else:
            grad_mixed = x.new_empty((n, B * T, C))
        # The products are written into the gradient in place (out=): no second (n, M, C) temporary.
        if first is not None:
            torch.mm(grad_first, first.t(), out=grad_mixed[0])
        if rest is not None and rest.dim() == 2:
            torch.mm(grad_rest, rest.t(), out=grad_mixed[split])
        elif rest is not None:
            torch.bmm(grad_rest, rest.transpose(1, 2), out=grad_mixed[split:])
        grad_mixed = grad_mixed.view(n, B, T, C)
        if lora is None:
            grad_x, grad_prev, grad_mix, _ = torch.ops.drwkv.token_mix_backward(x, prev, mix, None, grad_mixed)
            return grad_x, grad_prev, grad_mix, None, grad_w_first, grad_w_rest
        # The lora's gradient overwrites the mix's.
        grad_x, grad_prev, grad_mix = torch.ops.drwkv.token_mix_backward_inplace(x, prev, mix, lora, grad_mixed)
        return grad_x, grad_prev, grad_mix, grad_mixed, grad_w_first, grad_w_rest


def project_token_mix(x, prev, mix, lora, first, rest):
    """``MixedProjections`` where the token-mix op runs in float32 or float64 outside autocast; elsewhere
    the same products of ``token_mix``'s output, with autograd saving that output."""
    B, T, C = x.shape
    mix = mix.reshape(-1, C)
    if x.device.type == "cpu" and x.dtype in KERNEL_DTYPES and not autocast_enabled():
        return MixedProjections.apply(x, x.new_zeros(B, C) if prev is None else prev, mix, lora, first, rest)
    mixed = token_mix(x, prev, mix, lora).view(-1, B * T, C)
    if first is None:
        return None, _rest_product(mixed, 0, rest)
    if rest is None:
        return mixed[0] @ first, None
    if rest.dim() == 2:
        xf, xr = mixed.unbind(0)
        return xf @ first, xr @ rest
    xw, xs = FirstAndRest.apply(mixed)
    return xw @ first, torch.bmm(xs, rest)
